import threading

import numpy as np
import pytest

from gspr.index import PAD_ID, ExactIndex, VectorIndex, load_index, make_index
from bench._vectors import unit_vectors


def brute_force(db_ids, db, queries, k):
    """Reference: float64 distances to every row, ties broken by id."""
    d = ((queries[:, None, :].astype(np.float64) - db[None].astype(np.float64)) ** 2).sum(-1)
    order = np.lexsort((np.broadcast_to(db_ids, d.shape), d), axis=1)[:, :k]
    return db_ids[order], np.take_along_axis(d, order, axis=1)



def test_exact_equals_brute_force():
    rng = np.random.default_rng(0)
    db, q = unit_vectors(3000, 64, rng), unit_vectors(50, 64, rng)
    ids = rng.permutation(10_000)[:3000].astype(np.int64)
    index = make_index("exact", dim=64)
    assert isinstance(index, VectorIndex)
    index.add(ids, db)
    got_ids, got_d = index.search(q, 10)
    ref_ids, ref_d = brute_force(ids, db, q, 10)
    np.testing.assert_array_equal(got_ids, ref_ids)
    np.testing.assert_allclose(got_d, ref_d, rtol=1e-6)
    assert np.all(np.diff(got_d, axis=1) >= 0)


def test_exact_on_near_ties_that_float32_expansion_cannot_order():
    # Rows at distances 1e3 + delta with delta ~ 1e-5: |x|^2 - 2x.q in float32 has ~1e-4 error at this scale,
    # so the fast ranking alone would shuffle them; the float64 refinement must recover the true order.
    rng = np.random.default_rng(1)
    q = np.full((1, 8), 10.0, dtype=np.float32)
    base = q + rng.standard_normal((1, 8)).astype(np.float32) * 11.0
    db = np.repeat(base, 200, axis=0)
    db[:, 0] += np.linspace(0, 2e-3, 200, dtype=np.float32)[rng.permutation(200)]
    ids = np.arange(200, dtype=np.int64)
    index = ExactIndex(8)
    index.add(ids, db)
    got, _ = index.search(q, 5)
    ref, _ = brute_force(ids, db, q, 5)
    np.testing.assert_array_equal(got, ref)


def test_duplicate_vectors_are_ordered_by_id():
    index = ExactIndex(4)
    v = np.ones((1, 4), np.float32)
    index.add(np.array([7, 3, 5]), np.repeat(v, 3, axis=0))
    got, dist = index.search(v, 3)
    assert got.tolist() == [[3, 5, 7]] and dist.tolist() == [[0.0, 0.0, 0.0]]


def test_upsert_replaces_and_remove_forgets():
    index = ExactIndex(2)
    index.add(np.array([10, 11, 12]), np.array([[0, 0], [5, 0], [9, 0]], np.float32))
    index.add(np.array([11]), np.array([[100, 0]], np.float32))  # move id 11 far away
    assert len(index) == 3
    ids, dist = index.search(np.array([[5, 0]], np.float32), 3)
    # |5-9|^2 = 16, |5-0|^2 = 25, |5-100|^2 = 9025
    assert ids.tolist() == [[12, 10, 11]] and dist.tolist() == [[16.0, 25.0, 9025.0]]
    assert index.remove(np.array([10, 99])) == 1  # 99 was never stored
    assert len(index) == 2 and sorted(index.ids().tolist()) == [11, 12]
    ids, dist = index.search(np.array([[0, 0]], np.float32), 3)
    assert ids.tolist() == [[12, 11, PAD_ID]] and np.isinf(dist[0, 2])


def test_many_removals_match_brute_force_on_the_rest():
    rng = np.random.default_rng(2)
    db = unit_vectors(500, 16, rng)
    index = ExactIndex(16)
    index.add(np.arange(500), db)
    gone = rng.permutation(500)[:300]
    assert index.remove(gone) == 300
    keep = np.setdiff1d(np.arange(500), gone)
    q = unit_vectors(5, 16, rng)
    ref, _ = brute_force(keep, db[keep], q, 7)
    np.testing.assert_array_equal(index.search(q, 7)[0], ref)


def test_bad_input_names_the_argument():
    index = ExactIndex(4)
    with pytest.raises(ValueError, match="vectors"):
        index.add(np.arange(2), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="ids"):
        index.add(np.array([1, 1]), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="ids"):
        index.add(np.array([-1]), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="vectors"):
        index.add(np.array([1]), np.full((1, 4), np.nan))
    with pytest.raises(ValueError, match="k"):
        index.search(np.zeros((1, 4)), 0)
    with pytest.raises(ValueError, match="kind"):
        make_index("annoy")


def test_save_load_roundtrip(tmp_path):
    rng = np.random.default_rng(3)
    index = ExactIndex(8)
    index.add(np.arange(100) * 3, unit_vectors(100, 8, rng))
    index.remove(np.array([0, 3]))
    q = unit_vectors(4, 8, rng)
    path = tmp_path / "exact.npz"
    index.save(path)
    loaded = load_index(path)
    assert isinstance(loaded, ExactIndex) and len(loaded) == 98
    for a, b in zip(index.search(q, 5), loaded.search(q, 5)):
        np.testing.assert_array_equal(a, b)


def test_concurrent_searches_and_upserts_stay_consistent():
    rng = np.random.default_rng(4)
    index = ExactIndex(16)
    index.add(np.arange(1000), unit_vectors(1000, 16, rng))
    q = unit_vectors(8, 16, rng)
    errors = []

    def searcher():
        for _ in range(30):
            ids, dist = index.search(q, 10)
            if not (np.all(ids >= 0) and np.all(np.diff(dist, axis=1) >= 0)):
                errors.append("bad result")

    def writer():
        for j in range(30):
            index.add(np.arange(1000 + j * 10, 1010 + j * 10), unit_vectors(10, 16, rng))
            index.remove(np.arange(j * 10, j * 10 + 10))

    threads = [threading.Thread(target=searcher) for _ in range(3)] + [threading.Thread(target=writer)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(index) == 1000 and index.ids().min() == 300


def test_memory_estimate_covers_the_vectors():
    index = ExactIndex(64)
    index.add(np.arange(2000), np.zeros((2000, 64), np.float32))
    assert index.memory_bytes() >= 2000 * 64 * 4 + 2000 * 12
