"""Configuration of the Global Descriptor Generator: voxelisation and network sizes, with named presets.

Every constant of the paper's voxelisation and network lives here with the paper's value, so a checkpoint that stores its
``ModelConfig`` fully describes the network it holds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any


@dataclass(frozen=True)
class VoxelConfig:
    """Cylindrical voxelisation of a Gaussian scene, as GSPR does it."""

    theta_range_deg: tuple[float, float] = (0.0, 360.0)  # azimuth 180 + atan2(y, x), degrees
    rho_range_m: tuple[float, float] = (0.0, 120.0)  # horizontal radius
    z_range_m: tuple[float, float] = (0.0, 25.0)  # height in the ego frame
    initial_size: float = 1.0  # first edge s, the same on all three axes (degrees, metres, metres)
    size_step: float = 0.05  # adaptive step: shrink while too few voxels, grow while too many
    min_size: float = 0.05  # shrinking down to this gives up and falls back to initial_size
    max_size: float = 1.95  # growing up to this stops and takes a random target_voxels subset
    max_per_voxel: int = 20  # Gaussians kept per voxel, first come in row order
    max_voxels: int = 10_000  # voxels created per partition, first come
    target_voxels: int = 8192  # adaptive target; shortfalls are padded from the initial_size grid
    sample_size: int = 4096  # voxels drawn without replacement from the padded target_voxels
    seed: int = 0  # mixed with a hash of the scene, so one scene always gives the same rows
    #: "hash": GSPR's random draws, seeded from the scene's bytes (the shipped fast-cpu model); "spatial": voxels
    #: kept by spatial priority (gspr.gdg.sampling), stable under small perturbations and across CPUs
    sampling: str = "hash"
    #: "spatial" sampling's cells (gspr.gdg.sampling): the rank's cell and the tie-break's, metres
    priority_cells_m: tuple[float, float] = (0.5, 0.05)
    #: True: GSPR's adaptive edge (grow or shrink s towards target_voxels); False: always initial_size, the
    #: shortfall padded as usual, so that a small change of the scene never moves every cell boundary at once
    adaptive: bool = True

    def __post_init__(self) -> None:
        for name in ("theta_range_deg", "rho_range_m", "z_range_m"):
            lo, hi = getattr(self, name)
            if not hi > lo:
                raise ValueError(f"VoxelConfig.{name}: upper bound must exceed lower, got {(lo, hi)}")
        if not 0 < self.min_size < self.initial_size < self.max_size:
            raise ValueError("VoxelConfig: need 0 < min_size < initial_size < max_size")
        if self.size_step <= 0:
            raise ValueError("VoxelConfig.size_step must be positive")
        if self.max_per_voxel < 1 or self.max_voxels < 1:
            raise ValueError("VoxelConfig.max_per_voxel and max_voxels must be >= 1")
        if not 0 < self.sample_size <= self.target_voxels:
            raise ValueError("VoxelConfig.sample_size must be in (0, target_voxels]")
        if not 0 < self.priority_cells_m[1] <= self.priority_cells_m[0]:
            raise ValueError(f"VoxelConfig.priority_cells_m must be (coarse, fine) with 0 < fine <= coarse, "
                             f"got {self.priority_cells_m}")
        if self.sampling not in ("hash", "spatial", "cell"):
            raise ValueError(f"VoxelConfig.sampling must be 'hash', 'spatial' or 'cell', got {self.sampling!r}")
        if self.sampling == "cell" and self.adaptive:
            raise ValueError("VoxelConfig.sampling 'cell' names voxels by their cells on one fixed grid: "
                             "it needs adaptive=False")


#: a voxel row's input groups (columns of the 59 values, gspr.mgs.scene), the rows of the paper's feature ablation
FEATURE_GROUPS: dict[str, tuple[int, int]] = {
    "position": (0, 3), "scale": (3, 6), "rotation": (6, 10), "sh": (10, 58), "opacity": (58, 59),
}


@dataclass(frozen=True)
class ModelConfig:
    """The GSPR network. Stage order is fixed; only widths and counts vary by preset."""

    name: str = "gspr"
    points: int = 4096  # voxel rows per cloud fed to the model (VoxelConfig.sample_size rows are cut to this)
    copies: int = 2  # GSPR concatenates the cloud with itself (8192 rows); GSPR-L uses 1
    in_features: int = 56  # the non-xyz part of a 59-value row
    neighbours: int = 25  # J of the kNN graph
    support: int = 1  # S, support directions per output channel
    channels: tuple[int, int, int, int] = (64, 128, 256, 512)  # conv1; conv2; conv3; conv4 = conv5 = conv6
    pool_rate: int = 4  # each pooling keeps 1/pool_rate of the points (random subset)
    pool_neighbours: int = 4  # pooling takes the max over this many nearest neighbours, self excluded
    position_hidden: int = 512  # hidden width of the positional MLP on raw xyz
    heads: int = 8  # transformer encoder heads
    ffn: int = 1024  # transformer feed-forward width
    transformer_layers: int = 1
    clusters: int = 64  # NetVLAD K
    descriptor_dim: int = 256  # NetVLAD output, L2 normalised
    gating: bool = True  # NetVLAD context gating
    #: descriptor = normalised sum over the cloud turned to this many evenly spaced yaws (paper: 1, no pooling;
    #: 2 adds the cloud facing back, which makes a reversed revisit look the same; see gspr.gdg.augment)
    headings: int = 1
    #: eval-time pooling subsets summed into the descriptor (paper: 1). GSPR's random test-time pooling makes a
    #: descriptor depend on its subset; more draws average that out at that many times the cost.
    pool_draws: int = 1
    #: input groups withheld for the paper's feature ablations (names of FEATURE_GROUPS): their columns reach the
    #: network as zeros, and "position" also drops the positional MLP; xyz always builds the graph.
    ablate: tuple[str, ...] = ()
    #: standardise each cloud's colours per channel before the network (paper: off). Makes the descriptor blind
    #: to a per-channel gain and offset of the fitted colours (exposure, white balance, uniform haze;
    #: gspr.gdg.photometric); the pooling subsets are then seeded without the colour columns. It cost recall in
    #: the one model trained with it (docs/evaluation.md, "Lighting").
    color_norm: bool = False
    #: eval-time pooling subsets: "hash" draws them from a generator seeded by the cloud's bytes (the paper's
    #: random pooling, shipped fast-cpu model); "spatial" keeps the points of lowest spatial priority
    #: (gspr.gdg.sampling), which a small perturbation of the cloud hardly changes; "cell" (with a fixed voxel
    #: grid) ranks each row by its voxel's cell and lets every draw keep its own ``points`` of the whole voxel
    #: sample (``input_rows``), so no one subset is fixed for every scene. Training always draws.
    pool_order: str = "hash"
    #: express each cloud about its own mean in x and y before the network (paper: off, ego-centred). The
    #: positional MLP reads raw positions, so an ego-centred descriptor of a street seen from the other
    #: carriageway, several metres over, differs by that offset; about the cloud's mean it differs less.
    centre_xy: bool = False
    knn_workers: int = 2  # scipy cKDTree threads on CPU
    fused_conv: bool = True  # memory-lean graph-conv kernel (same values as the reference formulation)
    conv_chunk_elements: int = 1 << 18  # neighbour x channel products per chunk in the fused kernel (~1 MB)
    voxel: VoxelConfig = field(default_factory=VoxelConfig)

    @property
    def input_rows(self) -> int:
        """Rows an eval-mode forward takes per cloud: ``points``, or under the "cell" order the whole voxel
        sample, of which each pooling draw keeps its own ``points`` (so that draws average over the voxel subset
        too, not only over the poolings)."""
        return self.voxel.sample_size if self.pool_order == "cell" else self.points

    def __post_init__(self) -> None:
        if self.points > self.voxel.sample_size:
            raise ValueError(
                f"ModelConfig.points ({self.points}) exceeds voxel.sample_size ({self.voxel.sample_size})"
            )
        smallest = self.points * self.copies // self.pool_rate**2
        if smallest <= self.neighbours:
            raise ValueError(
                f"ModelConfig: {smallest} points after pooling cannot have {self.neighbours} neighbours"
            )
        if self.pool_neighbours > self.neighbours:
            raise ValueError("ModelConfig.pool_neighbours must not exceed neighbours (pooling reuses the kNN)")
        unknown = set(self.ablate) - set(FEATURE_GROUPS)
        if unknown:
            raise ValueError(f"ModelConfig.ablate: unknown {sorted(unknown)}, expected some of {sorted(FEATURE_GROUPS)}")
        if self.headings < 1 or self.pool_draws < 1:
            raise ValueError(f"ModelConfig.headings and pool_draws must be >= 1, got {self.headings}, {self.pool_draws}")
        if self.pool_order not in ("hash", "spatial", "cell"):
            raise ValueError(f"ModelConfig.pool_order must be 'hash', 'spatial' or 'cell', got {self.pool_order!r}")
        if self.pool_order == "cell" and (self.voxel.adaptive or self.copies != 1):
            raise ValueError("ModelConfig.pool_order 'cell' ranks rows by their voxel's cell on one fixed grid: "
                             "it needs voxel.adaptive=False and copies=1")
        if self.channels[3] % self.heads:
            raise ValueError("ModelConfig.channels[3] must be divisible by heads")

    @property
    def cloud_points(self) -> int:
        """Rows per cloud after duplication, as the network sees them."""
        return self.points * self.copies

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> "ModelConfig":
        known = {f.name for f in fields(ModelConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"ModelConfig: unknown fields {sorted(unknown)}")
        values = dict(data)
        values["channels"] = tuple(values.get("channels", ModelConfig.channels))
        values["ablate"] = tuple(values.get("ablate", ()))
        voxel = dict(values.pop("voxel", {}))
        for key in ("theta_range_deg", "rho_range_m", "z_range_m", "priority_cells_m"):
            if key in voxel:
                voxel[key] = tuple(voxel[key])
        return ModelConfig(voxel=VoxelConfig(**voxel), **values)


#: Named presets (hloc style). ``gspr`` and ``gspr-l`` are the paper's; ``fast-cpu`` keeps the architecture
#: family with fewer points and narrower layers so that it trains on two CPU cores (see docs/descriptor.md).
PRESETS: dict[str, ModelConfig] = {
    "gspr": ModelConfig(name="gspr", copies=2),
    "gspr-l": ModelConfig(name="gspr-l", copies=1),
    "fast-cpu": ModelConfig(
        name="fast-cpu",
        points=2048,
        copies=1,
        channels=(32, 64, 128, 256),
        position_hidden=256,
        heads=4,
        ffn=512,
        clusters=32,
        headings=2,  # a reversed revisit otherwise misses: see docs/descriptor.md, "Heading pooling"
        pool_draws=4,  # eval-time only: averages out the random pooling (docs/descriptor.md, "Pooling draws")
    ),
}


def preset(name: str) -> ModelConfig:
    """The named preset; raises naming the valid choices."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"preset: unknown {name!r}, expected one of {sorted(PRESETS)}") from None


def cell_settings(config: ModelConfig, edge: float) -> ModelConfig:
    """``config`` under the "cell" sampling and pooling (gspr.gdg.sampling): one fixed voxel grid of edge
    ``edge``, a voxel sample of all ``target_voxels`` rows, of which each pooling draw keeps its own ``points``."""
    voxel = replace(config.voxel, sampling="cell", adaptive=False, initial_size=edge,
                    sample_size=config.voxel.target_voxels)
    return replace(config, pool_order="cell", voxel=voxel)
