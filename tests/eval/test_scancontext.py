
import numpy as np
import pytest

from gspr.eval.baselines.scancontext import (
    ScanContextConfig,
    ScanContextIndex,
    make_descriptor,
    ring_key,
    scan_context_distance,
)
from tests.conftest import NUSCENES_FRAME

NUSCENES_LIDAR = NUSCENES_FRAME / "LIDAR_TOP.pcd.bin"


def rotate_z(points, degrees):
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return points @ R.T


def bin_centre_cloud(rng, config):
    """One point at the centre of about half the bins, with a random height."""
    r, s = np.meshgrid(np.arange(config.num_rings), np.arange(config.num_sectors), indexing="ij")
    occupied = rng.random(r.shape) < 0.5
    radius = (r[occupied] + 0.5) * config.max_range_m / config.num_rings
    az = np.radians((s[occupied] + 0.5) * 360.0 / config.num_sectors)
    z = rng.uniform(-1.5, 8.0, radius.size)
    return np.stack([radius * np.cos(az), radius * np.sin(az), z], axis=1)


def place(rng, n_objects=40):
    """A synthetic street: vertical objects (poles, walls, trees) of random size and height, sampled densely."""
    pts = []
    for _ in range(n_objects):
        cx, cy = rng.uniform(-60, 60, 2)
        w, d, h = rng.uniform(0.3, 8.0), rng.uniform(0.3, 3.0), rng.uniform(1.0, 12.0)
        m = int(30 * w * h)
        pts.append(np.stack([cx + rng.uniform(0, w, m), cy + rng.uniform(0, d, m), rng.uniform(-1.8, h, m)], 1))
    return np.concatenate(pts)


def test_descriptor_layout_and_heights():
    config = ScanContextConfig()
    # a point 10 m ahead (+x) 1 m above the sensor: ring floor(10 / 4) = 2, sector 0, value 1 + 2.0 (height)
    # a point 10 m to the left (+y): azimuth 90 deg -> sector 15; a point beyond 80 m is ignored
    pts = np.array([[10.0, 0, 1.0], [10.0, 0.0, -0.5], [0, 10.0, 0.0], [90.0, 0, 5.0]])
    d = make_descriptor(pts, config)
    assert d.shape == (20, 60) and d.dtype == np.float32
    assert d[2, 0] == pytest.approx(3.0) and d[2, 15] == pytest.approx(2.0)
    assert np.count_nonzero(d) == 2
    # occupancy ring key: ring 2 has 2 of 60 bins occupied
    assert ring_key(d)[2] == pytest.approx(2 / 60) and ring_key(d).sum() == pytest.approx(2 / 60)
    with pytest.raises(ValueError, match="points"):
        make_descriptor(np.zeros((5, 2)))


@pytest.mark.parametrize("k", [1, 7, 30, 59])
def test_rotation_by_whole_sectors_is_a_column_shift(k):
    config = ScanContextConfig()
    cloud = bin_centre_cloud(np.random.default_rng(k), config)
    d = make_descriptor(cloud, config)
    d_rot = make_descriptor(rotate_z(cloud, 6.0 * k), config)
    np.testing.assert_array_equal(d_rot, np.roll(d, k, axis=1))
    np.testing.assert_array_equal(ring_key(d_rot), ring_key(d))
    dist, shift = scan_context_distance(d_rot, d)
    assert dist[0] == pytest.approx(0.0, abs=1e-6) and shift[0] == k


@pytest.mark.skipif(not NUSCENES_LIDAR.exists(), reason="shared nuScenes frame not available")
def test_real_nuscenes_scan_rotated_matches_itself():
    pts = np.fromfile(NUSCENES_LIDAR, dtype=np.float32).reshape(-1, 5)[:, :3].astype(np.float64)
    d = make_descriptor(pts)
    assert np.count_nonzero(d) > 200  # a real street fills many bins
    d_rot = make_descriptor(rotate_z(pts, 6.0 * 13))
    # whole-sector rotation: only points within float rounding of a sector edge can change bins
    assert np.mean(d_rot == np.roll(d, 13, axis=1)) > 0.99
    dist, shift = scan_context_distance(d_rot, d)
    assert shift[0] == 13 and dist[0] < 0.01
    # the same scan shifted 20 m is a different place to the descriptor
    far = make_descriptor(pts + np.array([20.0, 0, 0]))
    assert scan_context_distance(d, far)[0][0] > 0.3


def test_distance_zero_for_identical_larger_for_different():
    rng = np.random.default_rng(0)
    a, b = make_descriptor(place(rng)), make_descriptor(place(rng))
    assert scan_context_distance(a, a)[0][0] == pytest.approx(0.0, abs=1e-6)
    d_ab = scan_context_distance(a, b)[0][0]
    assert d_ab > 0.2
    # hand case: one column each, same direction -> 0; orthogonal columns -> 1; no common column -> 1
    x = np.zeros((20, 60), np.float32)
    y = np.zeros((20, 60), np.float32)
    x[0, 0], y[1, 0] = 1.0, 1.0  # column 0 of x is e0, of y is e1
    assert scan_context_distance(x, y)[0][0] == pytest.approx(1.0)
    y[0, 0] = 1.0  # y's column is now (e0 + e1) / sqrt 2: cosine 1 / sqrt 2
    assert scan_context_distance(x, y)[0][0] == pytest.approx(1 - 1 / np.sqrt(2))


def test_retrieval_finds_the_right_place_under_rotation_and_noise():
    rng = np.random.default_rng(1)
    places = [place(rng) for _ in range(30)]
    index = ScanContextIndex()
    index.add(np.stack([make_descriptor(p) for p in places]))
    assert len(index) == 30
    truth = rng.permutation(30)[:12]
    queries = []
    for t in truth:
        p = places[t]
        p = p[rng.random(len(p)) < 0.7]  # another scan sees 70 % of the points
        p = rotate_z(p, rng.uniform(0, 360)) + np.array([0.4, -0.3, 0.0]) + rng.normal(0, 0.03, p.shape)
        queries.append(make_descriptor(p))
    idx, dist = index.search_many(np.stack(queries), k=3)
    assert np.all(idx[:, 0] == truth)
    # right place near 0.1, the runner-up near 0.65: the margin is wide
    assert np.all(dist[:, 0] < 0.3) and np.all(dist[:, 1] > 0.5)
    assert np.all(np.diff(dist, axis=1) >= 0)
    one_idx, one_dist = index.search(queries[0], k=3)
    np.testing.assert_array_equal(one_idx, idx[0])
    # asking for more than the database holds pads with -1
    small = ScanContextIndex()
    small.add(queries[0])
    assert small.search(queries[0], k=3)[0].tolist() == [0, -1, -1]
