"""Registration of a query's local map to a candidate place's: transform, score and uncertainty.

Retrieval gives a candidate whose heading relative to the query is unknown (a street driven the other way is the
same place), so a local ICP alone would fail. The global initialisation is a yaw sweep seeded by Scan Context:
both clouds' Scan Context descriptors are compared at every column shift, and the best few shifts (plus the
reverse of the best) seed a coarse point-to-plane ICP on downsampled clouds; the best coarse result is refined by
point-to-plane ICP at full resolution (Open3D). This is the loop-closure recipe of SC-A-LOAM and LIO-SAM.
The fine ICP and the full-resolution normals it needs are nearly half of the cost, so they can be left out
(``register(..., refine=False)``) and run later (:func:`refine`) for the candidates that contend for the answer.

The score is the fitness (fraction of query points with a candidate point within ``inlier_m``) and the inlier
RMSE. The uncertainty comes from the point-to-plane normal equations at the solution: H = sum J^T J with
J = [(p x n)^T, n^T] per inlier, so a flat road or a corridor leaves an eigenvalue of H near zero (a direction
the geometry does not constrain); covariance = rmse^2 H^-1, state order (rx, ry, rz, tx, ty, tz).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import scipy.fft
from scipy.spatial import cKDTree

from gspr.eval.baselines.scancontext import ScanContextConfig, make_descriptor
from gspr.verify.geometry import LocalMap


@dataclass(frozen=True)
class RegistrationConfig:
    #: Scan Context layout used only to seed the yaw (ground-level frame: no sensor height offset)
    scancontext: ScanContextConfig = ScanContextConfig(num_rings=20, num_sectors=60, max_range_m=50.0,
                                                       lidar_height_m=1.0)
    #: best Scan Context shifts tried (at least this many degrees apart); the reverse of the best is added
    yaw_seeds: int = 2
    seed_separation_deg: float = 30.0
    #: extra yaws tried at this spacing (0: none); a fallback when Scan Context is uninformative
    sweep_deg: float = 30.0
    #: bird's-eye correlation that finds each seed yaw's translation: cell size, half extent, largest offset
    bev_cell_m: float = 1.0
    bev_extent_m: float = 40.0
    max_offset_m: float = 12.0
    #: seeds (best bird's-eye correlation first) refined by the coarse ICP
    icp_seeds: int = 2
    #: query points (of the coarse cloud) that score the starts
    quick_points: int = 400
    coarse_voxel_m: float = 1.0
    #: coarse ICP stages (max correspondence distance, iterations)
    coarse_stages: tuple[tuple[float, int], ...] = ((3.0, 15), (1.0, 10))
    fine_distance_m: float = 0.6
    fine_iterations: int = 20
    #: an ICP stage stops once fitness and inlier RMSE change by less than this fraction between iterations
    #: (Open3D's default, 1e-6, lets a stage that oscillates at the micrometre level run every iteration)
    icp_tolerance: float = 1e-4
    #: correspondence distance that defines an inlier for the score
    inlier_m: float = 0.4
    normal_radius_m: float = 1.2
    normal_max_nn: int = 20
    #: fewer points than this on either side: not registered
    min_points: int = 30

    def __post_init__(self) -> None:
        if self.yaw_seeds < 1 or self.icp_seeds < 1:
            raise ValueError(f"yaw_seeds, icp_seeds: expected >= 1, got {self.yaw_seeds}, {self.icp_seeds}")
        if not self.coarse_stages or any(d <= 0 or n < 1 for d, n in self.coarse_stages):
            raise ValueError("coarse_stages: expected (distance > 0, iterations >= 1) pairs")
        for name in ("coarse_voxel_m", "fine_distance_m", "inlier_m", "normal_radius_m", "icp_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Registration:
    """Query -> candidate registration. ``transform`` maps query ego points into the candidate's ego frame
    (it is the query's pose in the candidate's frame)."""

    transform: np.ndarray  # (4, 4)
    fitness: float  # inlier fraction of the query's points
    rmse: float  # inlier RMSE, metres
    inliers: int
    information: np.ndarray  # (6, 6) point-to-plane normal matrix, order rx, ry, rz, tx, ty, tz
    covariance: np.ndarray  # (6, 6) rmse^2 H^-1 (pseudo-inverse when H is singular)
    #: smallest eigenvalue of the translation block of H per inlier (0: a direction is unconstrained)
    constraint: float
    seed_yaw_deg: float
    #: False: the coarse ICP's pose, scored on the full clouds, with the information of the coarse clouds (on town
    #: 7 the translation covariance came out wider than refined for 80 % of such hits); the fine ICP was left out
    #: (gspr.verify's cascade)
    refined: bool = True

    @property
    def yaw_deg(self) -> float:
        return float(np.degrees(np.arctan2(self.transform[1, 0], self.transform[0, 0])))


def _o3d():
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def _cloud(points: np.ndarray):
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, np.float64))
    return pcd


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def shift_distances(query_sc: np.ndarray, candidate_sc: np.ndarray) -> np.ndarray:
    """(S,) Scan Context column distance of the query to the candidate rolled by each shift (the paper's mean
    column cosine distance over columns non-empty in both; 1 where none is)."""
    s = query_sc.shape[1]
    qn = np.linalg.norm(query_sc, axis=0)
    cn = np.linalg.norm(candidate_sc, axis=0)
    q = query_sc / np.where(qn > 0, qn, 1.0)
    c = candidate_sc / np.where(cn > 0, cn, 1.0)
    rolled = (np.arange(s)[None, :] - np.arange(s)[:, None]) % s  # rolled[shift, j]: candidate column at j
    sim = np.einsum("rj,rsj->sj", q, c[:, rolled])
    valid = (qn > 0)[None, :] & (cn > 0)[rolled]
    count = valid.sum(axis=1)
    return np.where(count > 0, 1.0 - np.where(valid, sim, 0.0).sum(axis=1) / np.maximum(count, 1), 1.0)


def yaw_seeds(query: LocalMap, candidate: LocalMap, config: RegistrationConfig) -> list[float]:
    """Candidate yaws (radians) of the query -> candidate transform, best first.

    ``roll(candidate_sc, s)`` matching the query means the candidate's structure appears rotated by
    ``s * 360 / S`` degrees in the query, so the query -> candidate yaw is the negative of that."""
    sc = config.scancontext
    return _seeds_from(make_descriptor(query.points, sc), make_descriptor(candidate.points, sc), config)


def _seeds_from(query_sc: np.ndarray, candidate_sc: np.ndarray, config: RegistrationConfig) -> list[float]:
    sc = config.scancontext
    dist = shift_distances(query_sc, candidate_sc)
    step = 2 * np.pi / sc.num_sectors
    sep = int(np.ceil(np.radians(config.seed_separation_deg) / step))
    chosen: list[int] = []
    for s in np.argsort(dist, kind="stable"):
        if all(min((s - t) % sc.num_sectors, (t - s) % sc.num_sectors) >= sep for t in chosen):
            chosen.append(int(s))
        if len(chosen) == config.yaw_seeds:
            break
    yaws = [-s * step for s in chosen]
    yaws.append(yaws[0] + np.pi)
    if config.sweep_deg > 0:
        yaws.extend(np.radians(np.arange(0.0, 360.0, config.sweep_deg)))
    return [float(np.arctan2(np.sin(y), np.cos(y))) for y in yaws]


def _bev(points: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    n = int(round(2 * config.bev_extent_m / config.bev_cell_m))
    ij = np.floor((points[:, :2] + config.bev_extent_m) / config.bev_cell_m).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < n), axis=1)
    grid = np.zeros((n, n), np.float32)
    grid[ij[ok, 0], ij[ok, 1]] = 1.0
    return grid


class BirdsEye:
    """A candidate's occupancy spectrum, computed once and correlated with each rotated query.

    The grids are zero-padded only as far as the largest offset needs (a shift of at most ``max_offset_m`` never
    wraps around), which keeps the FFTs a third of the size of a full double-size padding."""

    def __init__(self, candidate_xy: np.ndarray, config: RegistrationConfig):
        self.config = config
        self.n = int(round(2 * config.bev_extent_m / config.bev_cell_m))
        reach = int(np.ceil(config.max_offset_m / config.bev_cell_m))
        self.size = scipy.fft.next_fast_len(self.n + reach + 1, real=True)
        self.spectrum = self.spectrum_of(_bev(candidate_xy, config))
        shifts = np.fft.fftfreq(self.size, 1.0 / self.size)
        self.shifts = shifts * config.bev_cell_m
        self.allowed = np.abs(shifts) <= config.max_offset_m / config.bev_cell_m

    def spectrum_of(self, grid: np.ndarray) -> np.ndarray:
        """The padded spectrum of an occupancy grid (a rotated query's is passed to :meth:`translation`)."""
        return scipy.fft.rfft2(grid, (self.size, self.size))

    def translation(self, query_spectrum: np.ndarray, query_cells: float) -> tuple[np.ndarray, float]:
        """The xy shift t maximising the overlap of occupancy(query + t) with the candidate's, within
        ``max_offset_m`` (FFT cross-correlation); returns (t, overlap as a fraction of the query's cells)."""
        corr = scipy.fft.irfft2(self.spectrum * np.conj(query_spectrum), (self.size, self.size))
        corr = np.where(self.allowed[:, None] & self.allowed[None, :], corr, -np.inf)
        i, j = np.unravel_index(int(np.argmax(corr)), corr.shape)
        return np.array([self.shifts[i], self.shifts[j]]), float(corr[i, j] / max(query_cells, 1.0))


def _inlier_fractions(tree: cKDTree, points: np.ndarray, transforms: list[np.ndarray], distance: float) -> np.ndarray:
    """Per transform, the fraction of ``points`` with a tree point within ``distance`` once moved by it (in one
    tree query)."""
    if len(points) == 0:
        return np.zeros(len(transforms))
    moved = np.concatenate([points @ T[:3, :3].T + T[:3, 3] for T in transforms])
    d, _ = tree.query(moved, distance_upper_bound=distance)
    return np.isfinite(d).reshape(len(transforms), len(points)).mean(axis=1)


def _information(src: np.ndarray, tgt: np.ndarray, normals: np.ndarray) -> np.ndarray:
    J = np.concatenate([np.cross(src, normals), normals], axis=1)  # d(n . (R p + t - q)) / d(w, t) at w = 0
    return J.T @ J


class PreparedMap:
    """A local map's registration inputs, each computed once on first use: its Open3D clouds (full and coarse;
    copies with normals on the side that is registered to), the coarse cloud's kd-tree, its Scan Context and its
    bird's-eye spectrum. A query is prepared once for all its candidates; a stored place once for every query
    that retrieves it (gspr.verify.verify keeps the prepared places of recent queries). Threads may share one:
    each input is made once, under a lock, and never changed after."""

    def __init__(self, local_map: LocalMap, config: RegistrationConfig):
        self.local_map, self.config = local_map, config
        self._done: dict[str, object] = {}
        self._lock = threading.RLock()

    def __len__(self) -> int:
        return len(self.local_map)

    def _get(self, name: str, make):
        done = self._done.get(name)
        if done is None:
            with self._lock:
                if name not in self._done:
                    self._done[name] = make()
                done = self._done[name]
        return done

    @property
    def cloud(self):
        return self._get("cloud", lambda: _cloud(self.local_map.points))

    @property
    def coarse(self):
        return self._get("coarse", lambda: self.cloud.voxel_down_sample(self.config.coarse_voxel_m))

    @property
    def coarse_points(self) -> np.ndarray:
        return self._get("coarse_points", lambda: np.asarray(self.coarse.points))

    @property
    def coarse_target(self):
        """The coarse cloud with normals, for the coarse point-to-plane ICP onto this map."""
        def make():
            c = self.config
            cloud = _o3d().geometry.PointCloud(self.coarse)
            cloud.estimate_normals(_o3d().geometry.KDTreeSearchParamHybrid(radius=2.5 * c.coarse_voxel_m,
                                                                           max_nn=c.normal_max_nn))
            return cloud
        return self._get("coarse_target", make)

    @property
    def fine_target(self):
        """The full cloud with normals, for the fine ICP onto this map (only candidates that are refined)."""
        def make():
            c = self.config
            cloud = _o3d().geometry.PointCloud(self.cloud)
            cloud.estimate_normals(_o3d().geometry.KDTreeSearchParamHybrid(radius=c.normal_radius_m,
                                                                           max_nn=c.normal_max_nn))
            return cloud
        return self._get("fine_target", make)

    @property
    def tree(self) -> cKDTree:
        return self._get("tree", lambda: cKDTree(self.coarse_points))

    @property
    def scancontext(self) -> np.ndarray:
        return self._get("scancontext", lambda: make_descriptor(self.local_map.points, self.config.scancontext))

    @property
    def birds_eye(self) -> "BirdsEye":
        return self._get("birds_eye", lambda: BirdsEye(self.local_map.points[:, :2], self.config))

    def rotated_spectrum(self, yaw: float, like: "BirdsEye") -> tuple[np.ndarray, float]:
        """(occupancy spectrum, occupied cells) of this map's points rotated by ``yaw``, kept per yaw: a query
        tries the same sweep yaws (and often the same Scan Context yaws) against every candidate."""
        spectra = self._get("spectra", dict)
        key = (round(float(yaw), 9), like.size)
        if key not in spectra:
            grid = _bev(self.local_map.points[:, :2] @ yaw_matrix(yaw)[:2, :2].T, self.config)
            spectra[key] = (like.spectrum_of(grid), float(grid.sum()))
        return spectra[key]

    def prime(self, as_target: bool) -> "PreparedMap":
        """Compute what the role always needs now (the fine target is made on first use)."""
        if as_target:
            self.cloud, self.coarse_target, self.tree, self.scancontext, self.birds_eye
        else:
            self.cloud, self.coarse_points, self.scancontext
        return self


def _prepared(m: LocalMap | PreparedMap, config: RegistrationConfig) -> PreparedMap:
    return m if isinstance(m, PreparedMap) and m.config == config else PreparedMap(
        m.local_map if isinstance(m, PreparedMap) else m, config)


def register(query: LocalMap | PreparedMap, candidate: LocalMap | PreparedMap,
             config: RegistrationConfig | None = None, yaw_hint_rad: float | None = None,
             initial: np.ndarray | None = None, refine: bool = True) -> Registration:
    """Register the query's local map to the candidate's; raises ValueError when either is too small. Either
    side may be given prepared (:class:`PreparedMap`) so that its clouds, normals and spectra are reused.

    ``initial`` (query -> candidate, e.g. composed from another place's verified pose) replaces the global
    initialisation: only the last coarse ICP stage and the fine ICP run from it. ``refine=False`` leaves the fine
    ICP out: the coarse pose is scored (``Registration.refined`` False), and :func:`refine` can finish it."""
    config = config or RegistrationConfig()
    if len(query) < config.min_points or len(candidate) < config.min_points:
        raise ValueError(f"geometry: too few points to register ({len(query)} query, {len(candidate)} candidate; "
                         f"need {config.min_points})")
    q, c = _prepared(query, config), _prepared(candidate, config)
    reg = _o3d().pipelines.registration
    src_c, tgt_c = q.coarse, c.coarse_target
    p2l = reg.TransformationEstimationPointToPlane()
    if initial is not None:
        distance, iterations = config.coarse_stages[-1]
        T = np.asarray(initial, np.float64)
        result = reg.registration_icp(src_c, tgt_c, distance, T, p2l, _criteria(iterations, config))
        T = np.asarray(result.transformation)
        return _finish(q, c, T, float(np.arctan2(T[1, 0], T[0, 0])), config, refine, result.correspondence_set)
    seeds = _seeds_from(q.scancontext, c.scancontext, config)
    if yaw_hint_rad is not None:
        seeds.insert(0, float(yaw_hint_rad))
    bev, tree, src_pts = c.birds_eye, c.tree, q.coarse_points
    quick_pts = src_pts[:: max(1, len(src_pts) // config.quick_points)]  # start scoring on a spread subset
    starts = []  # (yaw, initial transform): each seed yaw from the origin and from its bird's-eye shift
    for yaw in seeds:
        T = yaw_matrix(yaw)
        starts.append((yaw, T))
        T = T.copy()
        T[:2, 3], _ = bev.translation(*q.rotated_spectrum(yaw, bev))
        starts.append((yaw, T))
    first_d = config.coarse_stages[0][0] / 2
    quick = _inlier_fractions(tree, quick_pts, [T for _, T in starts], first_d)
    starts = [starts[i] for i in np.argsort(quick, kind="stable")[::-1]]
    best_T, best_fit, best_seed, best_corr = np.eye(4), -1.0, seeds[0], None
    for yaw, T in starts[: config.icp_seeds]:
        for distance, iterations in config.coarse_stages:  # the last stage's fitness scores the seed
            result = reg.registration_icp(src_c, tgt_c, distance, T, p2l,
                                          _criteria(iterations, config))
            T = result.transformation
        if result.fitness > best_fit:
            best_T, best_fit, best_seed = np.asarray(T), float(result.fitness), yaw
            best_corr = result.correspondence_set
    return _finish(q, c, best_T, best_seed, config, refine, best_corr)


def refine(query: LocalMap | PreparedMap, candidate: LocalMap | PreparedMap, registration: Registration,
           config: RegistrationConfig | None = None) -> Registration:
    """The fine ICP from an unrefined registration's pose (returned as it is when already refined)."""
    if registration.refined:
        return registration
    config = config or RegistrationConfig()
    q, c = _prepared(query, config), _prepared(candidate, config)
    return _finish(q, c, registration.transform, np.radians(registration.seed_yaw_deg), config, True)


def _criteria(iterations: int, config: RegistrationConfig):
    return _o3d().pipelines.registration.ICPConvergenceCriteria(
        relative_fitness=config.icp_tolerance, relative_rmse=config.icp_tolerance, max_iteration=iterations)


def _finish(q: PreparedMap, c: PreparedMap, start: np.ndarray, seed_yaw: float, config: RegistrationConfig,
            refine: bool, coarse_correspondences=None) -> Registration:
    """The fine point-to-plane ICP from ``start`` (when ``refine``), then the score on the full clouds and the
    uncertainty at the solution: from the full clouds' inliers when refined, else from the correspondences of
    the last coarse ICP stage (Open3D returns them evaluated at its final transform, ``start``)."""
    reg = _o3d().pipelines.registration
    src, T = q.cloud, np.asarray(start, np.float64)
    if refine:
        tgt = c.fine_target
        T = np.asarray(reg.registration_icp(src, tgt, config.fine_distance_m, T,
                                            reg.TransformationEstimationPointToPlane(),
                                            _criteria(config.fine_iterations, config)).transformation)
    score = reg.evaluate_registration(src, c.cloud, config.inlier_m, T)
    n, rmse = len(score.correspondence_set), float(score.inlier_rmse)
    if refine:
        corr = np.asarray(score.correspondence_set, dtype=np.int64).reshape(-1, 2)
    else:
        src, tgt = q.coarse, c.coarse_target
        corr = np.asarray(coarse_correspondences, dtype=np.int64).reshape(-1, 2)
    if n >= 6 and corr.shape[0] >= 6:
        moved = np.asarray(src.points)[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
        H = _information(moved, np.asarray(tgt.points)[corr[:, 1]], np.asarray(tgt.normals)[corr[:, 1]])
        constraint = float(np.linalg.eigvalsh(H[3:, 3:])[0] / corr.shape[0])
        cov = (max(rmse, 1e-3) ** 2) * np.linalg.pinv(H)
    else:
        H, cov, constraint, rmse = np.zeros((6, 6)), np.full((6, 6), np.inf), 0.0, float("inf")
    return Registration(T, float(score.fitness), rmse, int(n), H, cov, constraint, float(np.degrees(seed_yaw)),
                        refine)


__all__ = ["PreparedMap", "Registration", "RegistrationConfig", "refine", "register", "shift_distances", "yaw_matrix",
           "yaw_seeds"]
