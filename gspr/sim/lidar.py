"""The LiDAR's response to the surfaces its beams hit: which pulses return, at what range and intensity.

A return is detected when the target's reach covers its range: reach = max_range * sqrt(rho_eff / rho_ref) with
rho_eff the near-infrared reflectivity times a softened incidence term (retroreflectors ignore incidence), so
dark asphalt at a grazing angle fades out near 20 m while bright walls are seen out to 70 m. Weather shortens
the reach and adds drop-outs; rain adds clutter returns from drops near the sensor. Ranges get Gaussian noise.
Real units differ laser by laser: each ring can carry its own power (a reach factor) and may misfire for a whole
sweep. Intensities follow the unit's scale: integers 0..255 on nuScenes (Velodyne's calibrated scale: diffuse
reflectivity in percent, retroreflectors above 100), a compressed reflectance 0..1 in two decimals on KITTI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.data.semantics import Label
from gspr.sim.config import ConditionConfig, LidarConfig
from gspr.sim.materials import SurfaceSample

#: rain clutter: range interval (m) and intensity interval of returns from drops.
CLUTTER_RANGE = (1.0, 6.0)
CLUTTER_INTENSITY = (1.0, 8.0)


@dataclass
class LidarReturns:
    points: np.ndarray  # (M, 4) float32: x, y, z in the LiDAR frame, intensity
    ray: np.ndarray  # (M,) index of the beam firing that produced each return
    label: np.ndarray  # (M,) uint8 semantic class of the surface hit (UNKNOWN for clutter)
    instance: np.ndarray  # (M,) int32 instance hit (-1 for none)
    true_range: np.ndarray  # (M,) float32 range before noise (clutter: its drawn range)
    origin: np.ndarray | None = None  # (M, 3) float32 where the sensor was at each firing, in the sweep's frame


def lidar_returns(t: np.ndarray, hit: np.ndarray, cos_incidence: np.ndarray, sample: SurfaceSample,
                  instance: np.ndarray, dirs: np.ndarray, cfg: LidarConfig, cond: ConditionConfig,
                  rng: np.random.Generator, beam_alive: np.ndarray | None = None,
                  reach_gain: np.ndarray | None = None, origins: np.ndarray | None = None) -> LidarReturns:
    """Returns of one sweep from per-ray hits (arrays over the sweep's rays; ``dirs`` in the LiDAR frame).

    ``beam_alive`` (bool) and ``reach_gain`` (float), per ray, carry the state of each ray's laser in this sweep;
    None leaves every laser alive at nominal power. ``origins`` (per ray, in the sweep's LiDAR frame) is where the
    sensor was when that ray fired, for a sweep skewed by the ego's motion; None: every ray from the origin.
    """
    n = t.shape[0]
    u_detect, u_pass = rng.random(n), rng.random(n)
    noise = rng.normal(0.0, 1.0, n)
    inoise = rng.normal(0.0, 1.0, n)
    refl = sample.reflectivity.astype(np.float64)
    rho = np.where(sample.retroreflective, refl, refl * np.abs(cos_incidence) ** cfg.incidence_exponent)
    max_range = cfg.max_range * cond.lidar_range_scale
    reach = max_range * np.sqrt(np.maximum(rho, 1e-6) / cfg.reference_reflectivity)
    if reach_gain is not None:
        reach = reach * reach_gain
    with np.errstate(over="ignore"):
        p_detect = 1.0 / (1.0 + np.exp((t - reach) / (cfg.edge_softness * reach)))
    keep_prob = p_detect * (1.0 - cfg.dropout) * (1.0 - cond.lidar_extra_dropout)
    keep = hit & (t >= cfg.min_range) & (t <= max_range) & (u_detect < keep_prob) & (u_pass >= sample.lidar_pass)
    if beam_alive is not None:
        keep &= beam_alive
    idx = np.nonzero(keep)[0]
    r = t[idx] + cfg.range_noise_std * noise[idx]
    lo, hi = cfg.retro_intensity
    diffuse = rho[idx] if cfg.intensity_exponent == 1.0 else np.maximum(rho[idx], 0.0) ** cfg.intensity_exponent
    diffuse = cfg.intensity_scale * diffuse + cfg.intensity_offset
    level = np.where(sample.retroreflective[idx], lo + (hi - lo) * np.clip(rho[idx], 0, 1), diffuse)
    intensity = _quantise(level + cfg.intensity_noise_std * inoise[idx], cfg)
    xyz = dirs[idx] * r[:, None]
    label = sample.label[idx]
    inst = instance[idx]
    true_range = t[idx]
    if cond.lidar_clutter > 0:
        crng = rng.random(n)
        clutter = crng < cond.lidar_clutter
        if beam_alive is not None:
            clutter &= beam_alive
        cidx = np.nonzero(clutter)[0]
        cr = rng.uniform(*CLUTTER_RANGE, cidx.size)
        closer = cr < np.where(keep[cidx], t[cidx], np.inf)
        cidx, cr = cidx[closer], cr[closer]
        replaced = np.isin(idx, cidx)
        idx, xyz, intensity, label, inst, true_range = (a[~replaced] for a in (idx, xyz, intensity, label, inst, true_range))
        ci = _quantise(rng.uniform(*CLUTTER_INTENSITY, cidx.size) * (cfg.intensity_max / 255.0), cfg)
        order = np.argsort(np.concatenate([idx, cidx]), kind="stable")
        idx = np.concatenate([idx, cidx])[order]
        xyz = np.concatenate([xyz, dirs[cidx] * cr[:, None]])[order]
        intensity = np.concatenate([intensity, ci])[order]
        label = np.concatenate([label, np.full(cidx.size, Label.UNKNOWN, np.uint8)])[order]
        inst = np.concatenate([inst, np.full(cidx.size, -1, np.int32)])[order]
        true_range = np.concatenate([true_range, cr])[order]
    origin = None
    if origins is not None:
        origin = origins[idx].astype(np.float32)
        xyz = xyz + origins[idx]
    points = np.column_stack([xyz, intensity]).astype(np.float32)
    return LidarReturns(points, idx, label.astype(np.uint8), inst.astype(np.int32), true_range.astype(np.float32),
                        origin)


def _quantise(level: np.ndarray, cfg: LidarConfig) -> np.ndarray:
    """Intensities on the unit's scale: rounded to its step and clipped to [0, intensity_max]."""
    if cfg.intensity_step == 1.0:
        return np.clip(np.round(level), 0, cfg.intensity_max)
    return np.clip(np.round(level / cfg.intensity_step) * cfg.intensity_step, 0, cfg.intensity_max)
