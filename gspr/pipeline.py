"""window -> MGS scene -> descriptor: the one entry point the service, the CLI and evaluation call.

Reads like the paper: the LiDAR prior initialises Gaussians (gspr.mgs.prior), the masked camera images fit
them (gspr.mgs.views, gspr.mgs.fit), and the descriptor network turns them into a 256-d vector (gspr.gdg).
Presets name whole configurations; ``lidar-only`` skips the image fit (the LiDAR-only baseline of the paper's
ablations: Gaussians straight from the coloured prior).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from gspr.data.errors import WindowValidationError
from gspr.data.window import SensorWindow
from gspr.gdg.identity import ModelIdentity, PipelineRecord, fingerprint
from gspr.mgs.fit import PRESETS as FIT_PRESETS
from gspr.mgs.fit import FitConfig, TrainView, fit, init_scene
from gspr.mgs.masks import ClientLabels, LidarGeometricSegmenter, MaskConfig, Segmenter
from gspr.mgs.prior import PriorConfig, build_prior
from gspr.mgs.scene import GaussianScene
from gspr.mgs.views import build_views

#: the model shipped with the package, used when no path is given.
_MODELS = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = _MODELS / "gspr-fast-cpu.pt"
#: the shipped model of each pipeline preset (its scenes differ, so each needs its own); ``paper`` has none yet
DEFAULT_MODELS: dict[str, Path] = {"fast-cpu": DEFAULT_MODEL, "lidar-only": _MODELS / "lidar-only.pt"}

Progress = Callable[[float, str], None]
SegmenterKind = Literal["auto", "client", "geometric"]


@dataclass(frozen=True)
class PipelineConfig:
    name: str
    prior: PriorConfig = field(default_factory=PriorConfig)
    #: None skips the photometric fit (LiDAR-only variant)
    fit: FitConfig | None = field(default_factory=lambda: FIT_PRESETS["fast-cpu"])
    #: auto: the client's labels when every camera has them, else the training-free LiDAR-geometric segmenter
    segmenter: SegmenterKind = "auto"
    masks: MaskConfig = field(default_factory=MaskConfig)
    #: stand every frame of a window on the current frame's road before MGS (``SensorWindow.on_road``): on for
    #: the real-sensor LiDAR model, whose real drives come with nuScenes' 2-D localisation; off where the
    #: sim-trained models' figures were made (their poses climb with the road)
    frames_on_road: bool = False

    def record(self, window_size: int = 3) -> PipelineRecord:
        """How this pipeline makes scenes of ``window_size``-frame windows: what a scene cache and a model's
        identity record (the fingerprint covers the whole configuration, not only its name)."""
        return PipelineRecord(self.name, fingerprint(self), int(window_size))


PRESETS: dict[str, PipelineConfig] = {
    "paper": PipelineConfig("paper", fit=FIT_PRESETS["paper"]),
    "fast-cpu": PipelineConfig("fast-cpu", fit=FIT_PRESETS["fast-cpu"]),
    # no dome: without images its points are uncoloured, and its radius (from the farthest returns) moves the whole
    # ring in and out of the voxel range under the least noise (docs/descriptor.md, "Stability")
    "lidar-only": PipelineConfig("lidar-only", prior=PriorConfig(dome=False), fit=None, frames_on_road=True),
}


#: the paper's MGS strategies, each of which its ablations switch off in turn
MGS_STRATEGIES = ("lidar-init", "dome", "static-mask", "dynamic-mask")


def check_strategies(strategies: tuple[str, ...]) -> None:
    """Refuse names that are not MGS strategies (the ``without`` setting of prepare and eval)."""
    unknown = sorted(set(strategies) - set(MGS_STRATEGIES))
    if unknown:
        raise ValueError(f"without: unknown MGS strategy {unknown}; choose from {list(MGS_STRATEGIES)}")


def without_strategies(config: PipelineConfig, strategies: tuple[str, ...]) -> PipelineConfig:
    """``config`` with MGS strategies switched off (the paper's ablations), named e.g. ``fast-cpu-no-dome`` so
    that its scenes get a cache of their own."""
    check_strategies(strategies)
    if not strategies:
        return config
    off = [s for s in MGS_STRATEGIES if s in strategies]  # canonical order, so one set has one name
    prior = dataclasses.replace(config.prior, dome="dome" not in off, lidar_init="lidar-init" not in off)
    masks = dataclasses.replace(config.masks, static_mask="static-mask" not in off,
                                dynamic_mask="dynamic-mask" not in off)
    name = config.name + "".join(f"-no-{s}" for s in off)
    return dataclasses.replace(config, name=name, prior=prior, masks=masks)


@dataclass
class SceneResult:
    scene: GaussianScene
    initial: GaussianScene  # the prior's Gaussians before fitting
    timings: dict[str, float]  # seconds per stage
    prior_stats: dict[str, int]
    losses: list[float]


@dataclass
class DescribeResult:
    descriptor: np.ndarray  # (256,) float32, L2-normalised
    timings: dict[str, float]
    n_gaussians: int


def make_segmenter(window: SensorWindow, kind: SegmenterKind) -> Segmenter:
    has_labels = all(c.labels is not None for f in window.frames for c in f.cameras)
    if kind == "client" or (kind == "auto" and has_labels):
        return ClientLabels()
    return LidarGeometricSegmenter()


def to_train_views(window: SensorWindow, config: PipelineConfig) -> list[TrainView]:
    """The window's camera images as fitting views at the preset's width (never wider than the narrowest camera)."""
    assert config.fit is not None
    cams = [c for f in window.frames for c in f.cameras]
    if not cams:
        raise ValueError("window has no cameras: the photometric fit needs images (use the lidar-only preset)")
    narrowest = min(c.width for c in cams)
    width = min(config.fit.max_width or narrowest, narrowest)  # fit.max_width None: full resolution
    return build_views(window, make_segmenter(window, config.segmenter), width, config.masks)


def build_scene(window: SensorWindow, config: PipelineConfig, progress: Progress | None = None,
                max_gaussians: int | None = None) -> SceneResult:
    """MGS: the window's Gaussian scene in its current frame's ego coordinates. A prior of more than
    ``max_gaussians`` Gaussians is refused before the fit (its cost grows with them)."""
    t0 = time.perf_counter()
    if config.frames_on_road:
        window = window.on_road()
    prior = build_prior(window, config.prior)
    if max_gaussians is not None and len(prior.points) > max_gaussians:
        raise WindowValidationError("frames", f"the window's LiDAR prior has {len(prior.points)} Gaussians, more "
                                              f"than the job limit {max_gaussians}")
    initial = scene = init_scene(prior.points, prior.colors)
    timings = {"prior": time.perf_counter() - t0}
    losses: list[float] = []
    if config.fit is not None:
        t1 = time.perf_counter()
        views = to_train_views(window, config)
        timings["views"] = time.perf_counter() - t1
        total = config.fit.iterations

        def on_iteration(i: int, loss: float) -> None:
            if progress is not None and (i % 20 == 0 or i == total):
                progress(i / total, f"fit {i}/{total} loss {loss:.4f}")

        result = fit(scene, views, config.fit, progress=on_iteration)
        scene, losses = result.scene, result.losses
        timings["fit"] = result.seconds
    return SceneResult(scene, initial, timings, dict(prior.stats), losses)


class Pipeline:
    """A configuration plus a lazily loaded descriptor model; cheap to construct and picklable, so worker
    processes can build their own."""

    def __init__(self, config: PipelineConfig, model_path: str | Path | None = None, device: str = "cpu",
                 window_size: int = 3):
        self.config = config
        self.window_size = int(window_size)
        if model_path is None and config.name not in DEFAULT_MODELS:
            raise ValueError(f"model_path: preset {config.name!r} ships no model; pass one trained on its scenes")
        self.model_path = Path(model_path) if model_path is not None else DEFAULT_MODELS[config.name]
        self.device = device
        self._model = None
        self._identity: ModelIdentity | None = None

    @staticmethod
    def load(preset: str = "fast-cpu", model_path: str | Path | None = None, device: str = "cpu",
             window_size: int = 3) -> "Pipeline":
        if preset not in PRESETS:
            raise ValueError(f"preset: unknown {preset!r}; one of {sorted(PRESETS)}")
        return Pipeline(PRESETS[preset], model_path, device, window_size)

    @property
    def descriptor_dim(self) -> int:
        return int(self.model.config.descriptor_dim)

    @property
    def model(self):
        if self._model is None:
            from gspr.gdg.checkpoint import identity_of, load_model

            if not self.model_path.is_file():
                raise FileNotFoundError(f"descriptor model not found at {self.model_path}")
            model = load_model(self.model_path, device=self.device)
            shipped_for = {p.resolve(): name for name, p in DEFAULT_MODELS.items()}.get(self.model_path.resolve())
            if "identity" not in model.meta and shipped_for not in (None, self.config.name):
                raise ValueError(f"model_path: {self.model_path.name} is the shipped model of pipeline "
                                 f"{shipped_for!r}, not {self.config.name!r}")
            self._identity = identity_of(model, self.config.record(self.window_size))  # refuses another preset's
            self._model = model
        return self._model

    @property
    def identity(self) -> ModelIdentity:
        """The model id of this pipeline's descriptors (loads the model); see gspr.gdg.identity."""
        self.model
        return self._identity

    @property
    def model_id(self) -> str:
        return self.identity.id

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_model": None, "_identity": None}

    def scene(self, window: SensorWindow, progress: Progress | None = None,
              max_gaussians: int | None = None) -> SceneResult:
        return build_scene(window, self.config, progress, max_gaussians)

    def describe(self, window: SensorWindow, progress: Progress | None = None,
                 max_gaussians: int | None = None) -> DescribeResult:
        from gspr.gdg.describe import describe_scene

        result = self.scene(window, progress, max_gaussians)
        t = time.perf_counter()
        descriptor = describe_scene(result.scene, self.model)
        timings = {**result.timings, "descriptor": time.perf_counter() - t}
        if progress is not None:
            progress(1.0, "described")
        return DescribeResult(np.asarray(descriptor, dtype=np.float32), timings, len(result.scene))
