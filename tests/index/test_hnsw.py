import numpy as np
import pytest

from gspr.index import PAD_ID, ExactIndex, load_index, make_index
from gspr.index.faiss_index import HNSWConfig, HNSWIndex
from bench._vectors import unit_vectors



def recall_at_k(approx, exact):
    return np.mean([np.intersect1d(a, e).size / e.size for a, e in zip(approx, exact)])


def test_hnsw_recall_at_10_vs_exact_on_20k_random_256d():
    # clustered random data (1000 overlapping low-rank Gaussian clusters on the sphere): isotropic 256-d noise
    # has no neighbourhood structure at all and is no model of descriptors (bench/index_search.py measures both)
    rng = np.random.default_rng(0)
    x = unit_vectors(20_200, 256, rng, clusters=1000)
    db, q = x[:20_000], x[20_000:]
    ids = np.arange(20_000, dtype=np.int64) + 5
    exact, hnsw = ExactIndex(256), make_index("hnsw", dim=256, ef_construction=40)  # 40: half the build time
    exact.add(ids, db)
    hnsw.add(ids, db)
    ref, ref_d = exact.search(q, 10)
    got, got_d = hnsw.search(q, 10)
    assert recall_at_k(got, ref) >= 0.95
    assert np.all(np.diff(got_d, axis=1) >= 0)
    # distances of the hits are true squared L2 (from the flat storage), not approximations
    hit = got[:, 0] == ref[:, 0]
    np.testing.assert_allclose(got_d[hit, 0], ref_d[hit, 0], rtol=1e-5)


def test_upsert_and_remove_by_tombstone():
    index = HNSWIndex(2, HNSWConfig(rebuild_fraction=1.0))  # never rebuild: exercise the tombstones
    index.add(np.array([10, 11, 12]), np.array([[0, 0], [5, 0], [9, 0]], np.float32))
    index.add(np.array([11]), np.array([[100, 0]], np.float32))
    assert len(index) == 3 and index.num_tombstones == 1
    ids, dist = index.search(np.array([[5, 0]], np.float32), 3)
    assert ids.tolist() == [[12, 10, 11]] and dist.tolist() == [[16.0, 25.0, 9025.0]]
    assert index.remove(np.array([12, 42])) == 1
    ids, dist = index.search(np.array([[9, 0]], np.float32), 3)
    assert ids.tolist() == [[10, 11, PAD_ID]] and np.isinf(dist[0, 2])


def test_rebuild_after_many_removals_keeps_results():
    rng = np.random.default_rng(1)
    db = unit_vectors(2000, 32, rng)
    index = HNSWIndex(32, HNSWConfig(rebuild_fraction=0.2, ef_search=200))
    index.add(np.arange(2000), db)
    index.remove(np.arange(0, 300))  # 15 %: tombstones only
    assert index.num_tombstones == 300
    index.remove(np.arange(300, 500))  # 25 % > 20 %: rebuilt
    assert index.num_tombstones == 0 and len(index) == 1500
    exact = ExactIndex(32)
    exact.add(np.arange(500, 2000), db[500:])
    q = unit_vectors(50, 32, rng)
    got, _ = index.search(q, 10)
    assert got.min() >= 500
    assert recall_at_k(got, exact.search(q, 10)[0]) >= 0.95


def test_save_load_roundtrip_with_tombstones(tmp_path):
    rng = np.random.default_rng(2)
    index = HNSWIndex(16, HNSWConfig(ef_search=32, rebuild_fraction=0.9))
    index.add(np.arange(500) * 2, unit_vectors(500, 16, rng))
    index.remove(np.arange(0, 100, 2))
    index.save(tmp_path / "h.npz")
    loaded = load_index(tmp_path / "h.npz")
    assert isinstance(loaded, HNSWIndex) and loaded.config.ef_search == 32
    assert len(loaded) == 450 and loaded.num_tombstones == 50
    q = unit_vectors(10, 16, rng)
    for a, b in zip(index.search(q, 5), loaded.search(q, 5)):
        np.testing.assert_array_equal(a, b)
    loaded.add(np.array([1]), q[:1])  # still mutable after loading
    assert loaded.search(q[:1], 1)[0].tolist() == [[1]]
    loaded.compact()
    assert loaded.num_tombstones == 0 and len(loaded) == 451
    assert loaded.search(q[:1], 1)[0].tolist() == [[1]]


def test_config_validation():
    with pytest.raises(ValueError, match="rebuild_fraction"):
        HNSWConfig(rebuild_fraction=0.0)
    with pytest.raises(ValueError, match="ef_search"):
        make_index("hnsw", dim=8, ef_search=0)


def test_memory_estimate_and_ef_search_tuning():
    rng = np.random.default_rng(3)
    index = HNSWIndex(32)
    index.add(np.arange(1000), unit_vectors(1000, 32, rng))
    # at least the flat storage (1000 x 32 float32) plus level-0 links (2 M int32 per node)
    assert index.memory_bytes() >= 1000 * 32 * 4 + 1000 * 2 * 16 * 4
    index.set_ef_search(8)
    assert index.config.ef_search == 8 and index.config.m == 16
    ids, _ = index.search(unit_vectors(2, 32, rng), 20)  # efSearch is raised to k, so 20 hits come back
    assert np.all(ids >= 0)
