from dataclasses import replace

import pytest

from gspr.sim.config import TOWN_PRESETS, ConditionConfig, SimConfig, SimConfigError, config_to_dict

from .conftest import sim_config


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(frames=0), "frames"),
        (dict(traversals=0), "traversals"),
        (dict(seed=-1), "seed"),
        (dict(rig=replace(SimConfig().rig, width=4)), "rig.width"),
        (dict(rig=replace(SimConfig().rig, image_encoding="bmp")), "rig.image_encoding"),
        (dict(lidar=replace(SimConfig().lidar, min_range=80.0)), "lidar.min_range"),
        (dict(town=replace(TOWN_PRESETS["tiny"], nodes_x=1)), "town.nodes_x"),
        (dict(traversal=replace(SimConfig().traversal, conditions=("sunny",))), "traversal.conditions"),
        (dict(traversal=replace(SimConfig().traversal, overlap=(0.9, 0.5))), "traversal.overlap"),
    ],
)
def test_bad_settings_name_their_field(change, field):
    with pytest.raises(SimConfigError) as err:
        replace(SimConfig(), **change).validate()
    assert err.value.field == field
    assert field in str(err.value)


def test_bad_condition_names_its_field():
    bad = replace(SimConfig().conditions["night"], contrast=0.0)
    cfg = replace(SimConfig(), conditions={**SimConfig().conditions, "night": bad})
    with pytest.raises(SimConfigError, match=r"conditions\.night\.contrast"):
        cfg.validate()


def test_schedule_cycles_conditions_and_direction():
    cfg = sim_config(traversals=7)
    names = [cfg.condition_of(k).name for k in range(7)]
    assert names == ["day_clear", "night", "rain", "dusk", "fog", "day_overcast", "day_clear"]
    assert [cfg.reversed_of(k) for k in range(4)] == [False, False, True, False]


def test_config_tree_is_plain_json():
    import json

    tree = config_to_dict(sim_config())
    assert json.loads(json.dumps(tree)) == tree
    assert tree["rig"]["cameras"][0]["name"] == "CAM_FRONT"
    assert isinstance(SimConfig().conditions["fog"], ConditionConfig)
