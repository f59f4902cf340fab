"""A synthetic multi-traversal driving world: a procedural town revisited under changed conditions.

    world = SimWorld(SimConfig(seed=0, traversals=3, frames=40))
    with world.traversal(1) as sim:          # the night drive
        f = sim.frame(0)                     # f.frame: gspr.data.window.Frame; f.gt_pose: the true pose

    # the sensor mix (a LiDAR unit per traversal) on streets with kerbs, medians and slopes
    cfg = SimConfig(town=with_real_streets(TOWN_PRESETS["default"]),
                    traversal=replace(SimConfig().traversal, lidar_models=SENSOR_MIX))

``gspr sim`` (``gspr.sim.cli``) writes whole datasets in the ``gspr.data.dataset`` format. Names are imported on
first use, so that importing the command line (``gspr --help``) does not load Open3D.
"""

from importlib import import_module

_EXPORTS = {
    "CONDITIONS": "gspr.sim.config",
    "LIDAR_MODELS": "gspr.sim.config",
    "SENSOR_MIX": "gspr.sim.config",
    "TOWN_PRESETS": "gspr.sim.config",
    "ConditionConfig": "gspr.sim.config",
    "LidarConfig": "gspr.sim.config",
    "RoadConfig": "gspr.sim.config",
    "SimConfig": "gspr.sim.config",
    "SimConfigError": "gspr.sim.config",
    "TownConfig": "gspr.sim.config",
    "with_real_streets": "gspr.sim.config",
    "GenerationSummary": "gspr.sim.generate",
    "generate": "gspr.sim.generate",
    "SimFrame": "gspr.sim.world",
    "SimWorld": "gspr.sim.world",
    "TraversalSim": "gspr.sim.world",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'gspr.sim' has no attribute {name!r}")
