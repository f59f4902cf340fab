"""Training loop for the descriptor over a scene cache (GSPR's recipe), resumable at any checkpointed step.

One step is one tuple (query, 2 positives, 6 negatives) through the network as a batch of 9 clouds, the lazy
triplet loss (or InfoNCE, ``TrainConfig.loss``), and an Adam update; StepLR halves the learning rate every 5
epochs. Each epoch ends with AR@N on held-out traversals. All randomness (query order, tuple draws, pooling
subsets) derives from (seed, epoch, step), so a run resumed from a checkpoint takes exactly the steps the killed
one would have.

Files in the output directory: ``checkpoint.pt`` (full training state, every ``checkpoint_every`` steps and at
each epoch end), ``model.pt`` (the shipped format, after each epoch), ``history.json`` and ``curves.png``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm import tqdm

from gspr.gdg.augment import rotate_rows_z
from gspr.gdg.cache import CacheEntry, SceneCache
from gspr.gdg.checkpoint import save_model
from gspr.gdg.config import ModelConfig, preset
from gspr.gdg.curves import plot_curves
from gspr.gdg.identity import fingerprint
from gspr.gdg.loss import DEFAULT_MARGIN, DEFAULT_TEMPERATURE, LOSSES, tuple_loss
from gspr.gdg.model import GDGModel
from gspr.gdg.opacity import OpacityJitter, jitter_opacity
from gspr.gdg.photometric import LightingJitter, jitter_lighting
from gspr.gdg.tuples import TupleConfig, TupleSampler
from gspr.eval.metrics import recall_at_n, search_topk

#: fields that may change between a run and its resumption without changing what is computed (validation
#: settings only change what is reported).
_RESUMABLE_CHANGES = frozenset({"epochs", "progress", "device", "threads", "val_database", "keep_epoch_models"})


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "fast-cpu"  # model preset (see gspr.gdg.config.PRESETS)
    epochs: int = 10  # paper: 10
    learning_rate: float = 1e-5  # paper: 1e-5; fast-cpu on the synthetic cache learns at 3e-5..1e-4, collapses at 3e-4
    lr_step_epochs: int = 5  # paper: StepLR step 5
    lr_gamma: float = 0.5  # paper: gamma 0.5
    #: "triplet" (the paper's lazy triplet) or "infonce" (a softmax over the tuple that a collapsed embedding
    #: does not satisfy; see gspr.gdg.loss).
    loss: str = "triplet"
    margin: float = DEFAULT_MARGIN  # paper: 0.5; triplet only
    temperature: float = DEFAULT_TEMPERATURE  # infonce only, on squared distances
    #: paper: "hardest" (max over positives). "best" (PointNetVLAD's min) keeps small synthetic caches from
    #: collapsing: a reversed-direction revisit is often the hardest positive and at first matches nothing.
    positive: str = "hardest"
    #: largest |yaw| (degrees) of the random rotation given to every training cloud; 0: none (the paper),
    #: 180: any heading (teaches the yaw invariance that reversed revisits need; see gspr.gdg.augment).
    augment_yaw_deg: float = 0.0
    #: random lighting change per training cloud (gspr.gdg.photometric); None: none (the paper). Meant for
    #: lighting the training towns lack (night); it lets training run longer without falling back, and the
    #: shipped model was trained with it (docs/evaluation.md, "Lighting").
    lighting: LightingJitter | None = None
    #: random strength of the fit's opacity change per training cloud (gspr.gdg.opacity); None: none (the
    #: paper). Meant for rain, where the fit leaves opacity at its start.
    opacity: OpacityJitter | None = None
    #: std (m) of Gaussian noise added to every training row's position; 0: none (the paper). Real LiDAR moves
    #: voxel means by centimetres from one sweep to the next: a descriptor trained on exact simulated positions
    #: moves as far under that noise as between places 4 m apart (docs/descriptor.md, "Stability").
    position_noise_m: float = 0.0
    #: pooling draws averaged into each training descriptor; 1: one (the paper). With more, each draw keeps its
    #: own random rows of the whole voxel sample, as inference does under the cell order, so the loss sees a
    #: descriptor nearer the one searched (the shipped lidar-only model searches the mean of 24 draws).
    train_draws: int = 1
    tuples: TupleConfig = field(default_factory=TupleConfig)
    tuples_per_epoch: int = 0  # 0: one tuple per training query per epoch
    #: datasets of the cache to use (an entry's dataset is its traversal name before the '/'); (): all. Keeps a
    #: run reproducible after more towns are fitted into the same cache.
    datasets: tuple[str, ...] = ()
    val_traversals: tuple[str, ...] = ()  # held-out traversals; () holds out the last traversal by name
    val_radius_m: float = 9.0  # paper protocol (the public code uses 18 m)
    #: the validation database: "first", each dataset's first training traversal (the shape of ``gspr eval run``,
    #: where a reversed query must match a forward drive), or "all" training windows (any traversal can match)
    val_database: str = "first"
    recall_ns: tuple[int, ...] = (1, 5, 10)
    eval_batch: int = 8  # clouds per forward when computing validation descriptors
    checkpoint_every: int = 25  # steps between mid-epoch checkpoints
    keep_epoch_models: bool = False  # also write model-ep<N>.pt after each epoch, to select one afterwards
    seed: int = 0
    device: str = "auto"  # "auto" (CUDA when available), "cpu" or "cuda"
    threads: int = 0  # torch CPU threads; 0 leaves torch's default
    progress: bool = True  # tqdm progress bar

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError("TrainConfig.epochs must be >= 1")
        if self.learning_rate <= 0:
            raise ValueError("TrainConfig.learning_rate must be positive")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"TrainConfig.device: expected auto, cpu or cuda, got {self.device!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"TrainConfig.loss: expected one of {LOSSES}, got {self.loss!r}")
        if not (self.temperature > 0 and self.temperature != float("inf")):
            raise ValueError(f"TrainConfig.temperature must be positive and finite, got {self.temperature}")
        if self.val_database not in ("first", "all"):
            raise ValueError(f"TrainConfig.val_database: expected first or all, got {self.val_database!r}")
        if not 0.0 <= self.position_noise_m <= 1.0:
            raise ValueError(f"TrainConfig.position_noise_m must be in [0, 1] m, got {self.position_noise_m}")
        if not 0.0 <= self.augment_yaw_deg <= 180.0:
            raise ValueError(f"TrainConfig.augment_yaw_deg must be in [0, 180], got {self.augment_yaw_deg}")
        if not 1 <= self.train_draws <= 64:
            raise ValueError(f"TrainConfig.train_draws must be in [1, 64], got {self.train_draws}")
        if self.checkpoint_every < 1 or self.eval_batch < 1:
            raise ValueError("TrainConfig.checkpoint_every and eval_batch must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    epoch: int  # epochs completed
    step: int  # steps done in the current (unfinished) epoch; 0 when epochs are complete
    history: dict[str, Any]
    finished: bool


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: cuda requested but torch.cuda.is_available() is False")
    return torch.device(name)


def _selected(entries: list[CacheEntry], config: TrainConfig) -> list[CacheEntry]:
    """The entries of ``config.datasets`` (all of them when it is empty)."""
    if not config.datasets:
        return entries
    unknown = set(config.datasets) - {e.dataset for e in entries}
    if unknown:
        raise ValueError(f"datasets: {sorted(unknown)} not in the cache (has {sorted({e.dataset for e in entries})})")
    return [e for e in entries if e.dataset in config.datasets]


def _split(entries: list[CacheEntry], config: TrainConfig) -> tuple[list[CacheEntry], list[CacheEntry]]:
    traversals = sorted({e.traversal for e in entries})
    held = set(config.val_traversals) if config.val_traversals else ({traversals[-1]} if len(traversals) > 1 else set())
    unknown = held - set(traversals)
    if unknown:
        raise ValueError(f"val_traversals: {sorted(unknown)} not in the cache (has {traversals})")
    train = [e for e in entries if e.traversal not in held]
    val = [e for e in entries if e.traversal in held]
    if not train:
        raise ValueError("val_traversals: every traversal is held out, nothing left to train on")
    return train, val


#: positions of different datasets (towns, drives) are in unrelated frames: each dataset is moved this far from
#: the others so that radius queries never pair windows across datasets (and any cross pair is a negative).
_DATASET_SPACING_M = 1e7


def _xy(entries: list[CacheEntry], datasets: list[str]) -> np.ndarray:
    """(N, 2) window positions, datasets kept apart (an entry's dataset is its traversal name before the '/')."""
    offset = {name: i * _DATASET_SPACING_M for i, name in enumerate(datasets)}
    return np.array([[e.x + offset[e.dataset], e.y] for e in entries], dtype=np.float64).reshape(-1, 2)


def validation_recall(
    query_desc: np.ndarray, db_desc: np.ndarray, query_xy: np.ndarray, db_xy: np.ndarray,
    radius_m: float = 9.0, ns: tuple[int, ...] = (1, 5, 10),
) -> dict[int, float]:
    """{N: AR@N in percent} of held-out windows against the training windows, over the held-out windows that
    have a training window within ``radius_m`` (the others cannot be found; NaN when none can)."""
    if query_desc.shape[0] != query_xy.shape[0] or db_desc.shape[0] != db_xy.shape[0]:
        raise ValueError("descriptors and positions must have the same number of rows")
    findable = np.flatnonzero(cKDTree(db_xy).query(query_xy, k=1)[0] <= radius_m) if len(db_xy) else np.array([], int)
    if findable.size == 0:
        return {n: float("nan") for n in ns}
    ranked, _ = search_topk(db_desc, query_desc[findable], k=min(max(ns), len(db_xy)))
    result = recall_at_n(query_xy[findable], db_xy, ranked, radii=(radius_m,), ns=ns, one_percent=False)
    return {n: result.recall_at(n) for n in ns}


def _seed(*parts: int) -> int:
    return int(np.random.default_rng(list(parts)).integers(0, 2**62))


class Validation:
    """The held-out half of a training split: AR@N of the held-out windows against training windows."""

    def __init__(self, cache: SceneCache, config: TrainConfig):
        self.cache, self.config = cache, config
        entries = _selected(cache.entries(), config)
        self.train_entries, self.val_entries = _split(entries, config)
        self.datasets = sorted({e.dataset for e in entries})

    def database(self) -> list[CacheEntry]:
        """The training windows that held-out windows are searched against (``TrainConfig.val_database``)."""
        if self.config.val_database == "all":
            return list(self.train_entries)
        first: dict[str, str] = {}
        for e in sorted(self.train_entries, key=lambda e: e.traversal):
            first.setdefault(e.dataset, e.traversal)
        return [e for e in self.train_entries if first[e.dataset] == e.traversal]

    def _descriptors(self, model: GDGModel, entries: list[CacheEntry], device: torch.device) -> np.ndarray:
        n, b = model.config.input_rows, self.config.eval_batch  # describe() is eval mode
        batches = (np.stack([self.cache.load(e.key)[:n] for e in entries[i : i + b]]) for i in range(0, len(entries), b))
        return np.concatenate([model.describe(torch.from_numpy(rows).to(device)) for rows in batches])

    def recall(self, model: GDGModel, device: torch.device | str = "cpu") -> dict[int, float]:
        """{N: AR@N in percent} of ``model``; {} without held-out windows."""
        if not self.val_entries:
            return {}
        database, device = self.database(), torch.device(device)
        return validation_recall(
            self._descriptors(model, self.val_entries, device), self._descriptors(model, database, device),
            _xy(self.val_entries, self.datasets), _xy(database, self.datasets), self.config.val_radius_m,
            self.config.recall_ns,
        )


class Trainer:
    """Holds the model, optimiser and data of one training run in ``out_dir``."""

    def __init__(self, cache: SceneCache, out_dir: str | Path, config: TrainConfig, model_config: ModelConfig | None = None):
        self.cache, self.out_dir, self.config = cache, Path(out_dir), config
        self.model_config = model_config or preset(config.preset)
        scenes = cache.pipeline
        if scenes is not None and scenes.voxel_sha256 and scenes.voxel_sha256 != fingerprint(self.model_config.voxel):
            raise ValueError(f"cache: {cache.root} was voxelised with other settings than model "
                             f"{self.model_config.name!r} describes with")
        short = [e.key for e in cache.entries() if e.points < self.model_config.points]
        if short:
            raise ValueError(f"cache: {len(short)} entries have fewer than {self.model_config.points} rows, e.g. {short[0]}")
        self.validation = Validation(cache, config)
        self.train_entries, self.val_entries = self.validation.train_entries, self.validation.val_entries
        self.sampler = TupleSampler(_xy(self.train_entries, self.validation.datasets), config.tuples)
        if self.sampler.queries.size == 0:
            raise ValueError("cache: no training window has both a positive and a negative")
        if config.threads:
            torch.set_num_threads(config.threads)
        self.device = _device(config.device)
        torch.manual_seed(config.seed)
        self.model = GDGModel(self.model_config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.learning_rate)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, step_size=config.lr_step_epochs, gamma=config.lr_gamma)
        self.epoch, self.step = 0, 0
        self.epoch_losses: list[float] = []
        self.history: dict[str, Any] = {"step_loss": [], "epochs": []}

    @property
    def steps_per_epoch(self) -> int:
        return self.config.tuples_per_epoch or int(self.sampler.queries.size)

    # ---- checkpoints -------------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def save_checkpoint(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.checkpoint_path.with_name("checkpoint.pt.tmp")
        torch.save(
            {
                "train_config": self.config.to_dict(),
                "model_config": self.model_config.to_dict(),
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "epoch": self.epoch,
                "step": self.step,
                "epoch_losses": list(self.epoch_losses),
                "history": json.dumps(self.history),
            },
            tmp,
        )
        tmp.replace(self.checkpoint_path)

    def resume(self) -> bool:
        """Load ``checkpoint.pt`` if there is one; refuses a checkpoint of a different configuration."""
        if not self.checkpoint_path.exists():
            return False
        state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
        if state["model_config"] != self.model_config.to_dict():
            raise ValueError(f"checkpoint: {self.checkpoint_path} was made with a different model configuration")
        stored, current = dict(state["train_config"]), self.config.to_dict()
        defaults = TrainConfig().to_dict()  # a setting newer than the checkpoint had its default's behaviour
        changed = {k for k in current if _jsonish(stored.get(k, defaults[k])) != _jsonish(current[k])}
        changed -= _RESUMABLE_CHANGES
        if changed:
            raise ValueError(f"checkpoint: {self.checkpoint_path} differs in training settings {sorted(changed)}")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.step = int(state["epoch"]), int(state["step"])
        self.epoch_losses = list(state["epoch_losses"])
        self.history = json.loads(state["history"])
        return True

    # ---- steps -------------------------------------------------------------------------------------------
    def _rows(self, entries: list[CacheEntry], rng: np.random.Generator | None = None) -> torch.Tensor:
        """Stacked rows of ``entries``; with ``rng``, each cloud turned by its own random yaw, relit, its
        opacities jittered and its positions perturbed, as configured (each jitter draws from its own stream, taken after the ones before
        it, so switching one on leaves the earlier draws alone)."""
        n = self.model_config.input_rows if self.config.train_draws > 1 else self.model_config.points
        rows = torch.from_numpy(np.stack([self.cache.load(e.key)[:n] for e in entries])).to(self.device)
        if rng is not None and self.config.augment_yaw_deg > 0:
            limit = np.radians(self.config.augment_yaw_deg)
            rows = rotate_rows_z(rows, torch.from_numpy(rng.uniform(-limit, limit, len(entries))).to(rows))
        if rng is not None and self.config.lighting is not None:
            rows = jitter_lighting(rows, np.random.default_rng(rng.integers(1 << 62)), self.config.lighting)
        if rng is not None and self.config.opacity is not None:
            rows = jitter_opacity(rows, np.random.default_rng(rng.integers(1 << 62)), self.config.opacity)
        if rng is not None and self.config.position_noise_m > 0:
            noise = np.random.default_rng(rng.integers(1 << 62)).normal(0.0, self.config.position_noise_m, rows[..., :3].shape)
            rows = torch.cat([rows[..., :3] + torch.from_numpy(noise).to(rows), rows[..., 3:]], dim=-1)
        return rows

    def train_step(self) -> float:
        order = np.random.default_rng([self.config.seed, self.epoch, 1]).permutation(self.sampler.queries)
        query = int(order[self.step % order.size])
        picks = self.sampler.sample(query, np.random.default_rng([self.config.seed, self.epoch, self.step, 2]))
        rows = self._rows([self.train_entries[i] for i in picks],
                          np.random.default_rng([self.config.seed, self.epoch, self.step, 4]))
        generator = torch.Generator().manual_seed(_seed(self.config.seed, self.epoch, self.step, 3))
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        loss = tuple_loss(self.model(rows, generator, self.config.train_draws), self.config.tuples.positives,
                          self.config.margin, self.config.positive, self.config.loss, self.config.temperature)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss is {loss.item()} at epoch {self.epoch + 1} step {self.step}")
        loss.backward()
        self.optimizer.step()
        return float(loss.item())

    def validate(self) -> dict[int, float]:
        return self.validation.recall(self.model, self.device)

    def _end_epoch(self) -> dict[str, Any]:
        lr = self.optimizer.param_groups[0]["lr"]
        self.scheduler.step()
        recall = self.validate()
        record = {
            "epoch": self.epoch + 1,
            "global_step": (self.epoch + 1) * self.steps_per_epoch,
            "loss": float(np.mean(self.epoch_losses)),
            "lr": lr,
            "recall": {str(k): v for k, v in recall.items()},
        }
        self.history["epochs"].append(record)
        self.epoch, self.step, self.epoch_losses = self.epoch + 1, 0, []
        self.save_checkpoint()
        meta = {
            "epoch": self.epoch, "val_recall": record["recall"], "val_radius_m": self.config.val_radius_m,
            "train_config": self.config.to_dict(), "cache": str(self.cache.root),
        }
        scenes = self.cache.pipeline  # the model's identity: these weights on the cache's scenes
        save_model(self.out_dir / "model.pt", self.model, meta=meta, pipeline=scenes)
        if self.config.keep_epoch_models:
            save_model(self.out_dir / f"model-ep{self.epoch}.pt", self.model, meta=meta, pipeline=scenes)
        (self.out_dir / "history.json").write_text(json.dumps(self.history, indent=1))
        plot_curves(self.history, self.out_dir / "curves.png")
        return record

    def run(self, stop_after_steps: int | None = None) -> TrainResult:
        """Train until ``config.epochs`` are done, or stop (checkpointed) after ``stop_after_steps`` steps."""
        taken = 0
        if "initial_recall" not in self.history:  # the untrained model's recall, the curve's epoch 0
            self.history["initial_recall"] = {str(k): v for k, v in self.validate().items()}
        while self.epoch < self.config.epochs:
            bar = tqdm(total=self.steps_per_epoch, initial=self.step, desc=f"epoch {self.epoch + 1}/{self.config.epochs}",
                       disable=not self.config.progress, leave=False)
            while self.step < self.steps_per_epoch:
                if stop_after_steps is not None and taken >= stop_after_steps:
                    bar.close()
                    self.save_checkpoint()
                    return TrainResult(self.out_dir, self.epoch, self.step, self.history, finished=False)
                loss = self.train_step()
                self.epoch_losses.append(loss)
                self.history["step_loss"].append([self.epoch * self.steps_per_epoch + self.step, loss])
                self.step += 1
                taken += 1
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}")
                if self.step % self.config.checkpoint_every == 0 and self.step < self.steps_per_epoch:
                    self.save_checkpoint()
            bar.close()
            record = self._end_epoch()
            if self.config.progress:
                recall = ", ".join(f"AR@{k} {v:.1f}" for k, v in record["recall"].items())
                tqdm.write(f"epoch {record['epoch']}: loss {record['loss']:.4f} lr {record['lr']:.2e} {recall}")
        return TrainResult(self.out_dir, self.epoch, 0, self.history, finished=True)


def _jsonish(value: Any) -> Any:
    """Tuples and lists compare equal after a checkpoint round trip."""
    if isinstance(value, (list, tuple)):
        return [_jsonish(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonish(v) for k, v in value.items()}
    return value


def train(
    cache_dir: str | Path,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    model_config: ModelConfig | None = None,
    resume: bool = True,
    stop_after_steps: int | None = None,
) -> TrainResult:
    """Train on the cache at ``cache_dir`` into ``out_dir``, continuing from its checkpoint when ``resume``."""
    trainer = Trainer(SceneCache.open(cache_dir), out_dir, config or TrainConfig(), model_config)
    if resume:
        trainer.resume()
    return trainer.run(stop_after_steps)
