"""Camera image formation: lighting of surface hits, sky, fog, and the camera's exposure, colour and noise.

Radiometry is linear RGB. A surface's radiance is albedo x (sky light + sun light x shadow + point lights)
+ emission + mirrored sky (Fresnel-weighted gloss); fog blends toward the lit fog colour with distance. The camera
then applies exposure with a soft shoulder, white balance (colour cast), vignetting, contrast loss, rain streaks,
shot and read noise, and display gamma, and quantises to 8 bits.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from gspr.sim.config import ConditionConfig, RenderConfig
from gspr.sim.materials import PALETTE, SurfaceSample
from gspr.sim.culling import shadow_mask
from gspr.sim.raycast import FrameScene, make_rays

#: sharpness of the sun's glow in the sky and its disc (cosine exponents), and glow strength.
SUN_GLOW_EXPONENT = 48.0
SUN_DISC_COS = 0.9995
SUN_GLOW = 0.25
SUN_DISC = 4.0  # radiance of the sun's disc per unit sun intensity
#: share of the sky light that reaches a vertical wall (a horizontal surface gets all of it).
SKY_SIDE_LIGHT = 0.55
#: street lamps: how strongly their light is aimed down (cosine exponent) and the nearest distance used (m).
LAMP_CONE_EXPONENT = 1.5
MIN_LIGHT_DISTANCE = 1.0
#: rain streaks: length as a fraction of the image height and slant (pixels across per pixel down).
STREAK_LENGTH = 0.08
STREAK_SLANT = 0.15
STREAK_BRIGHTNESS = (0.05, 0.2)
#: linear levels of the display-encoding table (finer than 8 bits so dark tones keep their gradations).
GAMMA_LEVELS = 8192


@dataclass
class FrameLights:
    sun: np.ndarray | None  # (3,) unit vector toward the sun, None when it is down or hidden
    lamps: np.ndarray  # (M, 3) lit street-lamp positions
    headlight: np.ndarray | None  # (3,) world position of the ego's headlights, None when off
    headlight_dir: np.ndarray  # (3,) their aim


def sun_direction(cond: ConditionConfig) -> np.ndarray | None:
    if cond.sun_intensity <= 0 or cond.sun_elevation_deg <= 0:
        return None
    el, az = np.radians(cond.sun_elevation_deg), np.radians(cond.sun_azimuth_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def sky_radiance(dirs: np.ndarray, cond: ConditionConfig) -> np.ndarray:
    """Radiance of the sky seen along unit ``dirs`` (N, 3): horizon-to-zenith gradient plus the sun's glow."""
    up = np.clip(dirs[:, 2], 0.0, 1.0)[:, None]
    w = np.sqrt(up)
    sky = (1 - w) * np.asarray(cond.sky_horizon, np.float32) + w * np.asarray(cond.sky_zenith, np.float32)
    below = dirs[:, 2] < 0
    sky[below] = np.asarray(cond.sky_horizon, np.float32) * 0.6  # mirrored rays that point down see the haze
    sun = sun_direction(cond)
    if sun is not None:
        c = np.clip(dirs @ sun.astype(np.float32), 1e-6, 1.0)
        glow = cond.sun_intensity * (SUN_GLOW * np.exp(SUN_GLOW_EXPONENT * np.log(c)) + SUN_DISC * (c > SUN_DISC_COS))
        sky = sky + glow[:, None] * np.asarray(cond.sun_color, np.float32)
    return sky.astype(np.float32)


def surface_radiance(p: np.ndarray, n: np.ndarray, d: np.ndarray, sample: SurfaceSample, lights: FrameLights,
                     cond: ConditionConfig, cfg: RenderConfig, scene: FrameScene) -> np.ndarray:
    """Linear radiance leaving N surface hits toward the camera (before fog)."""
    # sky light: full on surfaces facing up, SKY_SIDE_LIGHT on walls, less on the undersides
    sky_view = SKY_SIDE_LIGHT + (1 - SKY_SIDE_LIGHT) * n[:, 2]
    irr = (cond.ambient_intensity * sky_view)[:, None] * np.asarray(cond.ambient_color, np.float32)
    if lights.sun is not None:
        s = lights.sun.astype(np.float32)
        cos = n @ s
        lit = cos > 0
        if cfg.shadows and lit.any():
            idx = np.nonzero(lit)[0]
            origins = p[idx] + n[idx] * cfg.shadow_bias
            near_agents = shadow_mask(origins, scene.agent_corners, lights.sun) if cfg.cull_agents else None
            blocked = scene.occluded(make_rays(origins, s), near_agents)
            lit[idx[blocked]] = False
        irr += (np.where(lit, cos, 0.0) * cond.sun_intensity)[:, None] * np.asarray(cond.sun_color, np.float32)
    down = np.array([0.0, 0.0, -1.0])
    for lamp in lights.lamps:
        irr += (cond.street_lamps * _point_light(p, n, lamp, down, None))[:, None] * np.float32(PALETTE.lamp_light)
    if lights.headlight is not None:
        cone = (np.cos(np.radians(cfg.headlight_cone_deg[1])), np.cos(np.radians(cfg.headlight_cone_deg[0])))
        beam = _point_light(p, n, lights.headlight, lights.headlight_dir, cone)
        irr += (cond.headlights * beam)[:, None] * np.float32(cfg.headlight_color)
    rad = sample.albedo * irr + sample.emission
    glossy = np.nonzero(sample.gloss > 0)[0]
    if glossy.size:
        dn = np.einsum("ij,ij->i", d[glossy], n[glossy])
        refl = d[glossy] - 2 * dn[:, None] * n[glossy]
        fresnel = 0.04 + 0.96 * (1 - np.abs(dn)) ** 5
        rad[glossy] += (sample.gloss[glossy] * fresnel)[:, None] * sky_radiance(refl, cond)
    return rad


def _point_light(p: np.ndarray, n: np.ndarray, pos: np.ndarray, aim: np.ndarray,
                 cone: tuple[float, float] | None) -> np.ndarray:
    """Irradiance factor (cosine / distance^2 x beam shape) of a point light at ``pos`` aimed along ``aim``."""
    v = pos.astype(np.float32) - p
    dist2 = np.maximum(np.einsum("ij,ij->i", v, v), MIN_LIGHT_DISTANCE**2)
    inv = 1.0 / np.sqrt(dist2)
    cos_surface = np.clip(np.einsum("ij,ij->i", n, v) * inv, 0.0, 1.0)
    cos_beam = -(v @ aim.astype(np.float32)) * inv
    if cone is None:
        beam = np.clip(cos_beam, 0.0, 1.0) ** LAMP_CONE_EXPONENT
    else:
        lo, hi = cone
        x = np.clip((cos_beam - lo) / (hi - lo), 0.0, 1.0)
        beam = x * x * (3 - 2 * x)
    return cos_surface * beam / dist2


def apply_fog(rad: np.ndarray, t: np.ndarray, cond: ConditionConfig) -> np.ndarray:
    """Blend toward the fog colour, lit by the ambient and sun light, with transmittance exp(-density t)."""
    if cond.fog_density <= 0:
        return rad
    tau = np.exp(-cond.fog_density * np.minimum(t, 1e4))[:, None].astype(np.float32)
    light = cond.ambient_intensity * 0.6 + cond.sun_intensity * max(np.sin(np.radians(cond.sun_elevation_deg)), 0) * 0.2
    return rad * tau + (1 - tau) * np.asarray(cond.fog_color, np.float32) * np.float32(light)


def expose(rad: np.ndarray, vignette: np.ndarray, cond: ConditionConfig, cfg: RenderConfig,
           rng: np.random.Generator) -> np.ndarray:
    """Linear scene radiance (H, W, 3) -> the camera's uint8 RGB image."""
    h, w = vignette.shape
    x = rad * (cond.exposure * vignette)[..., None] * np.asarray(cond.white_balance, np.float32)
    x = 1.0 - np.exp(-x)  # soft shoulder instead of hard clipping of highlights
    if cond.contrast < 1.0:
        x = cond.contrast * x + (1 - cond.contrast) * x.mean(axis=(0, 1), keepdims=True)
    if cond.rain_streaks > 0:
        x = x + _rain_streaks(h, w, cond.rain_streaks, rng)[..., None]
    sigma = np.sqrt(cond.noise_read**2 + cond.noise_shot * np.maximum(x, 0.0))
    x = x + sigma * rng.standard_normal(x.shape, dtype=np.float32)
    levels = np.clip(x * (GAMMA_LEVELS - 1) + 0.5, 0, GAMMA_LEVELS - 1).astype(np.int32)
    return _gamma_table(cfg.gamma)[levels]


@lru_cache(maxsize=4)
def _gamma_table(gamma: float) -> np.ndarray:
    """Display encoding of GAMMA_LEVELS linear levels to uint8."""
    return (np.linspace(0.0, 1.0, GAMMA_LEVELS) ** (1.0 / gamma) * 255.0 + 0.5).astype(np.uint8)


def _rain_streaks(h: int, w: int, per_1000: float, rng: np.random.Generator) -> np.ndarray:
    """Bright, slightly slanted streaks of falling drops near the lens."""
    count = int(per_1000 * h * w / 1000)
    drops = np.zeros((h, w), np.float32)
    drops[rng.integers(0, h, count), rng.integers(0, w, count)] = rng.uniform(*STREAK_BRIGHTNESS, count).astype(np.float32)
    length = max(3, int(STREAK_LENGTH * h))
    kernel = np.zeros((length, length), np.float32)
    for k in range(length):
        kernel[k, int(round(length / 2 + (k - length / 2) * STREAK_SLANT))] = 1.0 / length
    return cv2.filter2D(drops, -1, kernel, borderType=cv2.BORDER_CONSTANT) * (length / 3.0)
