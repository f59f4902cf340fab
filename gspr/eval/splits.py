"""Database / query splits for place-recognition evaluation (GSPR's, AutoPlace's and LCPR's nuScenes protocols).

The recipe, shared by every protocol:
1. a frame is *available* only if the frames its sensor window needs exist (GSPR: [i-1, i, i+1]);
2. the database is thinned greedily: walking the frames in processing order, an available frame joins when it
   is more than ``db_spacing_m`` (3 m) from every frame already in the database;
3. queries come from the available frames that are not in the database, are thinned greedily the same way at
   ``query_spacing_m`` (9 m), and are kept only if some database frame lies closer than
   ``query_db_radius_m`` (9 m), so that every query has a true match.

Processing order is explicit and sorted (never a Python set's iteration order), so a split is a pure function
of its input. ``make_split`` is the generic form (optionally split by traversal or by time); ``nuscenes_splits``
is GSPR's nuScenes protocol with its data-preparation bugs fixed (see docs/evaluation.md).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

#: microseconds per day (nuScenes timestamps are in microseconds).
US_PER_DAY = 86_400 * 1_000_000


@dataclass(frozen=True)
class SplitConfig:
    #: database thinning distance (GSPR gen_index.py DIS_TH_DB = 3 m; LCPR and AutoPlace use 1 m).
    db_spacing_m: float = 3.0
    #: query thinning distance (DIS_TH_QUERY = 9 m).
    query_spacing_m: float = 9.0
    #: a query is kept only if its nearest database frame is closer than this (DIS_TH = 9 m).
    query_db_radius_m: float = 9.0
    #: frames the sensor window needs before / after the current one (GSPR: prev and next).
    window_before: int = 1
    window_after: int = 1
    #: nuScenes: queries taken before this many days since the location's first sample are training queries
    #: (SEPERATE_TH_BS = 105, SEPERATE_TH_SON = SEPERATE_TH_SQ = SEPERATE_TH_SHV = 15).
    train_days: dict[str, float] = field(
        default_factory=lambda: {
            "boston-seaport": 105.0,
            "singapore-onenorth": 15.0,
            "singapore-queenstown": 15.0,
            "singapore-hollandvillage": 15.0,
        }
    )
    #: nuScenes locations whose later queries are divided into validation and test (GSPR: Boston only).
    val_locations: tuple[str, ...] = ("boston-seaport",)
    #: fraction of the later (test + val) queries drawn for validation (GSPR: 25 %).
    val_fraction: float = 0.25
    #: seed of the validation draw (GSPR: random.seed(1)).
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("db_spacing_m", "query_spacing_m", "query_db_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected a positive distance, got {getattr(self, name)}")
        for name in ("window_before", "window_after"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction: expected a value in [0, 1), got {self.val_fraction}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["val_locations"] = list(self.val_locations)
        return d

    @staticmethod
    def from_dict(d: dict) -> "SplitConfig":
        d = dict(d)
        d["val_locations"] = tuple(d.get("val_locations", ()))
        return SplitConfig(**d)


@dataclass(frozen=True)
class FrameTable:
    """Columnar frame records. ``index`` is the frame's position within its traversal (consecutive frames
    differ by 1), ``timestamp`` is in seconds for ``make_split`` (any unit for ``nuscenes_splits``)."""

    ids: np.ndarray  # (n,) int64, unique
    traversal: np.ndarray  # (n,) str
    index: np.ndarray  # (n,) int64
    xy: np.ndarray  # (n, 2) float64, metres in one map frame
    timestamp: np.ndarray  # (n,) float64

    def __post_init__(self) -> None:
        if np.ndim(self.ids) != 1:
            raise ValueError(f"ids: expected a 1-D array, got shape {np.shape(self.ids)}")
        object.__setattr__(self, "ids", np.asarray(self.ids, dtype=np.int64))
        n = self.ids.shape[0]
        object.__setattr__(self, "traversal", np.asarray(self.traversal, dtype=str))
        object.__setattr__(self, "index", np.asarray(self.index, dtype=np.int64))
        object.__setattr__(self, "xy", np.asarray(self.xy, dtype=np.float64))
        object.__setattr__(self, "timestamp", np.asarray(self.timestamp, dtype=np.float64))
        for name, shape in (("traversal", (n,)), ("index", (n,)), ("xy", (n, 2)), ("timestamp", (n,))):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name}: expected shape {shape} to match ids, got {getattr(self, name).shape}")
        if np.unique(self.ids).size != n:
            raise ValueError("ids: frame ids must be unique")
        if not (np.all(np.isfinite(self.xy)) and np.all(np.isfinite(self.timestamp))):
            raise ValueError("xy/timestamp: must be finite")
        keys = np.rec.fromarrays([self.traversal, self.index])
        if np.unique(keys).size != n:
            raise ValueError("traversal/index: two frames share a (traversal, index) pair")

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class Split:
    """A database and a query set, as frame ids with their xy positions (row i of ``*_xy`` belongs to id i)."""

    name: str
    database_ids: np.ndarray  # (nd,) int64
    database_xy: np.ndarray  # (nd, 2) float64
    query_ids: np.ndarray  # (nq,) int64
    query_xy: np.ndarray  # (nq, 2) float64
    config: SplitConfig = field(default_factory=SplitConfig)

    @property
    def num_database(self) -> int:
        return int(self.database_ids.shape[0])

    @property
    def num_queries(self) -> int:
        return int(self.query_ids.shape[0])

    def to_json(self, path: str | Path) -> None:
        payload = {
            "name": self.name,
            "config": self.config.to_dict(),
            "database_ids": self.database_ids.tolist(),
            "database_xy": self.database_xy.tolist(),
            "query_ids": self.query_ids.tolist(),
            "query_xy": self.query_xy.tolist(),
        }
        Path(path).write_text(json.dumps(payload))

    @staticmethod
    def from_json(path: str | Path) -> "Split":
        d = json.loads(Path(path).read_text())
        return Split._from_parts(d["name"], d["config"], d["database_ids"], d["database_xy"], d["query_ids"], d["query_xy"])

    def save_npz(self, path: str | Path) -> None:
        np.savez(
            Path(path),
            name=np.array(self.name),
            config=np.array(json.dumps(self.config.to_dict())),
            database_ids=self.database_ids,
            database_xy=self.database_xy,
            query_ids=self.query_ids,
            query_xy=self.query_xy,
        )

    @staticmethod
    def load_npz(path: str | Path) -> "Split":
        with np.load(Path(path), allow_pickle=False) as d:
            return Split._from_parts(
                str(d["name"]), json.loads(str(d["config"])), d["database_ids"], d["database_xy"], d["query_ids"], d["query_xy"]
            )

    @staticmethod
    def _from_parts(name, config, db_ids, db_xy, q_ids, q_xy) -> "Split":
        return Split(
            name,
            np.asarray(db_ids, dtype=np.int64),
            np.asarray(db_xy, dtype=np.float64).reshape(-1, 2),
            np.asarray(q_ids, dtype=np.int64),
            np.asarray(q_xy, dtype=np.float64).reshape(-1, 2),
            SplitConfig.from_dict(config),
        )


# -- building blocks ----------------------------------------------------------------------------------------
def available_frames(frames: FrameTable, before: int, after: int) -> np.ndarray:
    """(n,) bool: frame i has ``before`` frames immediately before it and ``after`` immediately after it in its
    traversal (consecutive ``index`` values)."""
    n = len(frames)
    if n == 0:
        return np.zeros(0, dtype=bool)
    _, trav = np.unique(frames.traversal, return_inverse=True)
    order = np.lexsort((frames.index, trav))
    t, idx = trav[order], frames.index[order]
    new_run = np.ones(n, dtype=bool)
    new_run[1:] = (t[1:] != t[:-1]) | (idx[1:] != idx[:-1] + 1)
    run = np.cumsum(new_run) - 1
    run_start = idx[new_run][run]
    new_run_end = np.ones(n, dtype=bool)
    new_run_end[:-1] = new_run[1:]
    run_end = idx[new_run_end][run]
    ok = (idx - run_start >= before) & (run_end - idx >= after)
    out = np.empty(n, dtype=bool)
    out[order] = ok
    return out


def greedy_thin(xy: np.ndarray, candidates: np.ndarray, spacing: float) -> np.ndarray:
    """Rows of ``candidates`` (row indices into ``xy``, in processing order) kept by greedy thinning: a row is
    kept when it is more than ``spacing`` from every row kept before it. Uses a hash grid of cell ``spacing``,
    so it is linear in the number of candidates."""
    kept: list[int] = []
    grid: dict[tuple[int, int], list[int]] = {}
    spacing_sq = spacing * spacing
    cells = np.floor(xy[candidates] / spacing).astype(np.int64)
    for row, (cx, cy) in zip(candidates.tolist(), cells.tolist()):
        p = xy[row]
        near = False
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for other in grid.get((gx, gy), ()):
                    d = xy[other] - p
                    if d[0] * d[0] + d[1] * d[1] <= spacing_sq:
                        near = True
                        break
                if near:
                    break
            if near:
                break
        if not near:
            kept.append(row)
            grid.setdefault((cx, cy), []).append(row)
    return np.asarray(kept, dtype=np.int64)


def within_radius_of(xy: np.ndarray, rows: np.ndarray, reference_rows: np.ndarray, radius: float) -> np.ndarray:
    """The entries of ``rows`` whose nearest ``reference_rows`` frame is closer than ``radius`` (order kept)."""
    if rows.size == 0 or reference_rows.size == 0:
        return rows[:0]
    from scipy.spatial import cKDTree  # here: scipy.spatial costs 0.6 s to import (gspr --help imports this)

    dist, _ = cKDTree(xy[reference_rows]).query(xy[rows], k=1)
    return rows[dist < radius]


def _split_from_rows(name: str, frames: FrameTable, db_rows: np.ndarray, q_rows: np.ndarray, config: SplitConfig) -> Split:
    return Split(name, frames.ids[db_rows], frames.xy[db_rows], frames.ids[q_rows], frames.xy[q_rows], config)


def _queries(frames: FrameTable, candidates: np.ndarray, db_rows: np.ndarray, config: SplitConfig) -> np.ndarray:
    thinned = greedy_thin(frames.xy, candidates, config.query_spacing_m)
    return within_radius_of(frames.xy, thinned, db_rows, config.query_db_radius_m)


# -- generic split ------------------------------------------------------------------------------------------
def make_split(
    frames: FrameTable,
    config: SplitConfig | None = None,
    *,
    database_traversals: list[str] | None = None,
    query_traversals: list[str] | None = None,
    time_cutoff: float | None = None,
    name: str = "split",
) -> Split:
    """Database every ``db_spacing_m`` and queries every ``query_spacing_m`` from one set of frames.

    Frames are processed in chronological order (ties by id). Without options the database covers all frames
    and the queries are the remaining ones (GSPR's layout). ``database_traversals`` / ``query_traversals``
    restrict where each side may come from; ``time_cutoff`` puts frames before it in the database and frames at
    or after it in the queries (AutoPlace's layout). A frame is never both."""
    config = config or SplitConfig()
    order = np.lexsort((frames.ids, frames.timestamp))
    ok = available_frames(frames, config.window_before, config.window_after)
    db_pool, q_pool = ok.copy(), ok.copy()
    if database_traversals is not None:
        db_pool &= np.isin(frames.traversal, np.asarray(database_traversals, dtype=str))
    if query_traversals is not None:
        q_pool &= np.isin(frames.traversal, np.asarray(query_traversals, dtype=str))
    if time_cutoff is not None:
        db_pool &= frames.timestamp < time_cutoff
        q_pool &= frames.timestamp >= time_cutoff
    db_rows = greedy_thin(frames.xy, order[db_pool[order]], config.db_spacing_m)
    q_pool[db_rows] = False
    q_rows = _queries(frames, order[q_pool[order]], db_rows, config)
    return _split_from_rows(name, frames, db_rows, q_rows, config)


# -- nuScenes protocol --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NuScenesSample:
    """One nuScenes keyframe as the split needs it. ``info_idx`` is the sample's row in its location's info list
    (the id the split returns), ``scene_order`` the scene's position in that list, ``xy`` the LIDAR_TOP
    ego-pose translation, ``timestamp_us`` the sample timestamp in microseconds."""

    info_idx: int
    location: str
    scene: str
    scene_order: int
    timestamp_us: int
    xy: tuple[float, float]
    has_prev: bool
    has_next: bool


#: short names used for the split names, as GSPR's saved arrays (bs_db.npy, son_test_query.npy, ...).
LOCATION_ABBREVIATIONS = {
    "boston-seaport": "bs",
    "singapore-onenorth": "son",
    "singapore-queenstown": "sq",
    "singapore-hollandvillage": "shv",
}


def nuscenes_splits(samples: list[NuScenesSample], location: str, config: SplitConfig | None = None) -> dict[str, Split]:
    """GSPR's nuScenes protocol for one location with its data-preparation bugs fixed.

    Returns ``{"train": ..., "test": ...}`` plus ``"val"`` for ``config.val_locations``; all share one database,
    built over the whole location (not time-split). Samples are processed scene by scene in ``scene_order``,
    by timestamp within a scene, as GSPR walks its info list. Fixed relative to GSPR's gen_index.py:
    every query set (SON included) is filtered to queries with a database frame within 9 m; availability is
    looked up by frame, not by position in a subset; candidate order is sorted, not a set's; the database holds
    available frames only (GSPR seeds SON/SQ with frame 0, which has no predecessor). Use ``"val"``, not
    ``"test"``, for validation during training."""
    config = config or SplitConfig()
    if location not in config.train_days:
        raise ValueError(f"location: no train_days cut-off configured for {location!r}")
    mine = sorted((s for s in samples if s.location == location), key=lambda s: (s.scene_order, s.timestamp_us, s.info_idx))
    if not mine:
        raise ValueError(f"samples: none recorded at location {location!r}")
    scenes = np.array([s.scene for s in mine], dtype=str)
    ts = np.array([s.timestamp_us for s in mine], dtype=np.int64)
    rank = _rank_within(scenes, ts)
    frames = FrameTable(
        ids=np.array([s.info_idx for s in mine], dtype=np.int64),
        traversal=scenes,
        index=rank,
        xy=np.array([s.xy for s in mine], dtype=np.float64),
        timestamp=ts.astype(np.float64),
    )
    flags_ok = np.ones(len(mine), dtype=bool)
    if config.window_before:
        flags_ok &= np.array([s.has_prev for s in mine])
    if config.window_after:
        flags_ok &= np.array([s.has_next for s in mine])
    ok = available_frames(frames, config.window_before, config.window_after) & flags_ok

    processing = np.arange(len(mine))  # already sorted (scene_order, timestamp, info_idx)
    db_rows = greedy_thin(frames.xy, processing[ok], config.db_spacing_m)
    candidate = ok.copy()
    candidate[db_rows] = False
    days = (ts - ts.min()) / US_PER_DAY
    early = days < config.train_days[location]
    train_cand = processing[candidate & early]
    later_cand = processing[candidate & ~early]

    prefix = LOCATION_ABBREVIATIONS.get(location, location)
    parts = {"train": train_cand}
    if location in config.val_locations:
        n_val = int(len(later_cand) * config.val_fraction)
        is_val = np.zeros(len(later_cand), dtype=bool)
        is_val[np.random.default_rng(config.seed).choice(len(later_cand), size=n_val, replace=False)] = True
        parts["val"], parts["test"] = later_cand[is_val], later_cand[~is_val]
    else:
        parts["test"] = later_cand
    return {
        key: _split_from_rows(f"{prefix}_{key}", frames, db_rows, _queries(frames, cand, db_rows, config), config)
        for key, cand in parts.items()
    }


def _rank_within(groups: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """0-based rank of each entry by timestamp within its group."""
    order = np.lexsort((ts, groups))
    g = groups[order]
    start = np.ones(len(g), dtype=bool)
    start[1:] = g[1:] != g[:-1]
    first = np.maximum.accumulate(np.where(start, np.arange(len(g)), 0))
    rank = np.empty(len(g), dtype=np.int64)
    rank[order] = np.arange(len(g)) - first
    return rank


__all__ = [
    "FrameTable",
    "LOCATION_ABBREVIATIONS",
    "NuScenesSample",
    "Split",
    "SplitConfig",
    "available_frames",
    "greedy_thin",
    "make_split",
    "nuscenes_splits",
    "within_radius_of",
]
