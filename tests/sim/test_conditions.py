"""The same place under other light and weather: what changes in the images and the LiDAR, and what does not."""

from dataclasses import replace

import numpy as np
import pytest

from gspr.data.semantics import Label

FRAME = 3


@pytest.fixture(scope="module")
def same_place(tiny_world):
    """Frame 3 of the first traversal rendered under every condition preset."""
    return {name: tiny_world.traversal(0, condition=c).frame(FRAME) for name, c in tiny_world.cfg.conditions.items()}


def _img(sf, name="CAM_FRONT") -> np.ndarray:
    return next(c.image for c in sf.frame.cameras if c.name == name).astype(np.float64) / 255.0


def _mean(sf) -> float:
    return float(np.mean([c.image.mean() for c in sf.frame.cameras]))


def test_geometry_and_labels_do_not_depend_on_the_weather(same_place):
    ref = same_place["day_clear"]
    for name, sf in same_place.items():
        for a, b in zip(ref.frame.cameras, sf.frame.cameras):
            assert np.array_equal(a.labels, b.labels), name
        assert np.array_equal(ref.frame.boxes.center, sf.frame.boxes.center), name
        assert np.array_equal(ref.gt_pose, sf.gt_pose)


def test_night_is_dark_except_where_the_headlights_shine(tiny_world, same_place):
    day, night = same_place["day_clear"], same_place["night"]
    assert _mean(night) < 0.55 * _mean(day)
    unlit = replace(tiny_world.cfg.conditions["night"], headlights=0.0)
    dark = tiny_world.traversal(0, condition=unlit).frame(FRAME)
    h = _img(night).shape[0]
    ahead = _img(night)[h // 2 :].mean() / _img(dark)[h // 2 :].mean()
    behind = _img(night, "CAM_BACK").mean() / _img(dark, "CAM_BACK").mean()
    print(f"headlights brighten the road ahead x{ahead:.2f}, the view behind x{behind:.3f}")
    assert ahead > 1.3
    assert abs(behind - 1.0) < 0.03


def test_night_leaves_the_lidar_alone(same_place):
    day, night = len(same_place["day_clear"].frame.lidar), len(same_place["night"].frame.lidar)
    assert abs(night - day) < 0.02 * day


def test_fog_washes_out_distance(same_place):
    day, fog = same_place["day_clear"], same_place["fog"]
    assert _img(fog).std() < 0.7 * _img(day).std()
    cam = next(c for c in fog.frame.cameras if c.name == "CAM_FRONT")
    sky = cam.labels == Label.SKY
    assert sky.any()
    far = _img(fog)[sky]
    assert np.ptp(far.mean(axis=0)) < 0.06, "far away everything turns the fog's grey"
    assert far.std(axis=0).max() < 0.05, "... uniformly"
    assert len(fog.frame.lidar) < 0.97 * len(day.frame.lidar), "fog shortens the LiDAR's reach"


def test_rain_lowers_contrast_and_adds_lidar_drop_outs_and_clutter(same_place):
    day, rain = same_place["day_clear"], same_place["rain"]
    assert _img(rain).std() < _img(day).std()
    assert len(rain.frame.lidar) < 0.95 * len(day.frame.lidar)
    clutter = rain.lidar.label == Label.UNKNOWN
    assert clutter.any() and np.all(np.linalg.norm(rain.frame.lidar[clutter, :3], axis=1) < 6.5)


def test_dusk_has_a_warm_colour_cast(same_place):
    def red_over_blue(sf):
        img = np.concatenate([c.image.reshape(-1, 3) for c in sf.frame.cameras]).astype(float)
        return img[:, 0].mean() / img[:, 2].mean()

    assert red_over_blue(same_place["dusk"]) > 1.15 * red_over_blue(same_place["day_clear"])


def test_sun_casts_shadows_overcast_does_not(tiny_world, same_place):
    # the same road pixels: sunlit ones are much brighter than shadowed ones on a clear day only
    def road_spread(sf):
        cam = next(c for c in sf.frame.cameras if c.name == "CAM_FRONT")
        road = _img(sf).mean(axis=2)[cam.labels == Label.ROAD]
        return np.percentile(road, 95) / max(np.percentile(road, 5), 1e-3)

    assert road_spread(same_place["day_clear"]) > road_spread(same_place["day_overcast"])
