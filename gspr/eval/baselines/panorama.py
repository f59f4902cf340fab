"""Panorama thumbnails: the training-free image-only baseline.

The cheapest thing a user would try with cameras alone, after the low-resolution, patch-normalised image
matching of SeqSLAM (Milford and Wyeth, ICRA 2012), made heading-free the way Scan Context is:

1. **Descriptor.** The current frame's cameras are resampled onto one cylindrical panorama around the vehicle
   (azimuth counter-clockwise from ego +x, elevation from the horizon; each cell takes the camera that sees it
   nearest its optical axis), grey, area-averaged down to ``deg_per_px`` cells, then normalised locally (each
   cell by the mean and spread of the ``window_px`` square around it; SeqSLAM uses fixed patches instead, whose
   grid would pin shifts to multiples of the patch), which removes a local brightness gain and offset. A turn
   of the vehicle by a whole number of cells is then exactly a circular shift of the columns, whichever camera
   sees what.
2. **Distance.** 1 - the highest cosine similarity over every circular column shift (all shifts at once by an
   FFT along azimuth). A revisit driven the other way is the shift by half a turn.
3. **Search.** Exact: every database panorama is compared with the query.

Only directions matter (the cameras' offsets on the vehicle are ignored, as for points at infinity).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from gspr.data.window import Camera
from gspr.eval.baselines.grid_index import GridIndex, query_and_candidates


@dataclass(frozen=True)
class PanoramaConfig:
    #: cell size in azimuth and elevation (degrees); 360 must be a whole number of cells.
    deg_per_px: float = 2.0
    #: elevations covered, lowest and highest (degrees above the horizon); nuScenes' front cameras see about
    #: +-19 degrees.
    elevation_deg: tuple[float, float] = (-16.0, 16.0)
    #: side of the square (cells, odd) whose mean and spread normalise the cell at its centre.
    window_px: int = 5
    #: the cameras are sampled this many times finer per cell, then averaged (anti-aliasing).
    supersample: int = 4

    def __post_init__(self) -> None:
        if not self.deg_per_px > 0 or abs(360.0 / self.deg_per_px - round(360.0 / self.deg_per_px)) > 1e-6:
            raise ValueError(f"deg_per_px: 360 must be a whole number of cells, got {self.deg_per_px}")
        low, high = self.elevation_deg
        if not -90.0 < low < high < 90.0:
            raise ValueError(f"elevation_deg: expected -90 < low < high < 90, got {self.elevation_deg}")
        if self.supersample < 1:
            raise ValueError(f"supersample: expected a positive integer, got {self.supersample}")
        if self.window_px < 3 or self.window_px % 2 == 0 or self.window_px > min(self.shape):
            raise ValueError(f"window_px: expected an odd size from 3 to {min(self.shape)}, got {self.window_px}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the panorama."""
        low, high = self.elevation_deg
        return (int(round((high - low) / self.deg_per_px)), int(round(360.0 / self.deg_per_px)))


@functools.lru_cache(maxsize=8)
def _directions(config: PanoramaConfig) -> np.ndarray:
    """(rows * s, cols * s, 3) unit view directions in the ego frame of the supersampled panorama: row 0 at the
    top (highest elevation), column j at azimuth (j + 0.5) * step counter-clockwise from +x. The same for every
    frame, so made once per config (read-only)."""
    rows, cols = config.shape
    s = config.supersample
    step = config.deg_per_px / s
    el = np.radians(config.elevation_deg[1] - (np.arange(rows * s) + 0.5) * step)
    az = np.radians((np.arange(cols * s) + 0.5) * step)
    el, az = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    d.setflags(write=False)
    return d


def render_panorama(cameras: list[Camera], config: PanoramaConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(grey panorama (rows, cols) float32 in [0, 255], covered (rows, cols) bool) of one frame's cameras."""
    config = config or PanoramaConfig()
    if not cameras:
        raise ValueError("cameras: the frame has no camera images")
    d = _directions(config)
    best = np.full(d.shape[:2], -np.inf)
    grey = np.zeros(d.shape[:2], dtype=np.float32)
    for cam in cameras:
        image = np.asarray(cam.image)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"cameras[{cam.name}].image: expected H x W x 3, got {image.shape}")
        d_cam = d @ np.asarray(cam.cam_to_ego, dtype=np.float64)[:3, :3]  # R^T d for each direction
        z = d_cam[..., 2]
        p = d_cam @ np.asarray(cam.K, dtype=np.float64).T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
        h, w = image.shape[:2]
        sees = (z > 1e-6) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1) & (z > best)
        if not sees.any():
            continue
        g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        sampled = cv2.remap(g, np.where(sees, u, -1).astype(np.float32), np.where(sees, v, -1).astype(np.float32),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        grey[sees], best[sees] = sampled[sees], z[sees]
    covered = np.isfinite(best)
    rows, cols = config.shape
    s = config.supersample
    total = (grey * covered).reshape(rows, s, cols, s).sum(axis=(1, 3))
    count = covered.reshape(rows, s, cols, s).sum(axis=(1, 3))
    cell_covered = count * 2 >= s * s
    return np.where(cell_covered, total / np.maximum(count, 1), 0.0).astype(np.float32), cell_covered


def local_normalise(panorama: np.ndarray, covered: np.ndarray, window_px: int) -> np.ndarray:
    """Each covered cell minus the mean, over the spread, of the covered cells in the ``window_px`` square around
    it (wrapping round in azimuth, cut at the top and bottom); uncovered cells and textureless surroundings
    give 0."""
    r = window_px // 2
    m = covered.astype(np.float64)
    x = np.where(covered, panorama, 0.0).astype(np.float64)

    def box(a: np.ndarray) -> np.ndarray:
        padded = np.pad(np.pad(a, ((0, 0), (r, r)), mode="wrap"), ((r, r), (0, 0)))
        return cv2.boxFilter(padded, -1, (window_px, window_px), normalize=False,
                             borderType=cv2.BORDER_CONSTANT)[r:-r, r:-r]

    n = np.maximum(box(m), 1.0)
    mean = box(x) / n
    std = np.sqrt(np.maximum(box(x * x) / n - mean * mean, 0.0))
    return np.where(covered & (std > 1e-3), (x - mean) / np.maximum(std, 1e-3), 0.0).astype(np.float32)


def make_descriptor(cameras: list[Camera], config: PanoramaConfig | None = None) -> np.ndarray:
    """(rows, cols) float32 locally normalised grey panorama of one frame's cameras."""
    config = config or PanoramaConfig()
    panorama, covered = render_panorama(cameras, config)
    return local_normalise(panorama, covered, config.window_px)


def _spectra(descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(spectra along azimuth (m, R, C // 2 + 1), norms (m,)) of (m, R, C) descriptors: what the column-shift
    distance needs of each side."""
    d = np.asarray(descriptors, dtype=np.float64)
    return np.fft.rfft(d, axis=2), np.linalg.norm(d.reshape(d.shape[0], -1), axis=1)


def _shift_distance(q_spectrum: np.ndarray, q_norm: float, c_spectra: np.ndarray, c_norms: np.ndarray,
                    cols: int) -> tuple[np.ndarray, np.ndarray]:
    # corr[m, s] = sum_{r, j} q[r, j] * roll(c[m], s)[r, j] = sum q[r, j] c[m, r, j - s]
    corr = np.fft.irfft((q_spectrum[None] * np.conj(c_spectra)).sum(axis=1), n=cols, axis=1)
    norm = q_norm * c_norms
    sim = np.where(norm[:, None] > 0, corr / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
    shift = sim.argmax(axis=1)
    return (1.0 - sim[np.arange(sim.shape[0]), shift]).astype(np.float32), shift.astype(np.int64)


def panorama_distance(query: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column-shift cosine distance of ``query`` (R, C) to each of ``candidates`` (m, R, C) (or one (R, C)).

    Returns (distances (m,) in [0, 2], shifts (m,)): ``np.roll(candidate, shift, axis=1)`` is the alignment that
    attains the distance. A candidate or query with no texture is at distance 1 from everything."""
    q, c = query_and_candidates(query, candidates, np.float64)
    q_spectra, q_norms = _spectra(q[None])
    return _shift_distance(q_spectra[0], q_norms[0], *_spectra(c), q.shape[1])


class PanoramaIndex(GridIndex):
    """Exact search over panorama descriptors by the column-shift distance; entries numbered in insertion
    order."""

    def __init__(self, config: PanoramaConfig | None = None):
        self.config = config or PanoramaConfig()
        super().__init__(self.config.shape)

    def _rank(self, queries: np.ndarray, k: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        everything = np.arange(len(self))
        db_spectra, db_norms = _spectra(self._descriptors)  # once per search, not once per query
        q_spectra, q_norms = _spectra(queries)
        for q_spectrum, q_norm in zip(q_spectra, q_norms, strict=True):
            yield everything, _shift_distance(q_spectrum, q_norm, db_spectra, db_norms, self.config.shape[1])[0]


__all__ = ["PanoramaConfig", "PanoramaIndex", "local_normalise", "make_descriptor", "panorama_distance",
           "render_panorama"]
