import numpy as np
import pytest

from gspr.eval.splits import (
    FrameTable,
    NuScenesSample,
    Split,
    SplitConfig,
    available_frames,
    greedy_thin,
    make_split,
    nuscenes_splits,
)


def road(traversal, y, t0, ids_from, xs=range(0, 31)):
    """One traversal along the x axis at height y, one frame per metre, one second apart."""
    xs = list(xs)
    return dict(
        ids=np.arange(ids_from, ids_from + len(xs)),
        traversal=[traversal] * len(xs),
        index=np.arange(len(xs)),
        xy=np.array([[x, y] for x in xs], dtype=float),
        timestamp=t0 + np.arange(len(xs), dtype=float),
    )


def table(*parts):
    return FrameTable(**{k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]})


def test_greedy_thin_keeps_frames_strictly_beyond_the_spacing():
    xy = np.array([[x, 0.0] for x in range(11)])
    # 0 kept; 1..3 within 3 m of 0 (3 is exactly 3 m: not "more than"); 4 kept; 8 kept
    assert greedy_thin(xy, np.arange(11), 3.0).tolist() == [0, 4, 8]
    # processing order matters and is the caller's: walking backwards keeps 10, 6, 2
    assert greedy_thin(xy, np.arange(11)[::-1], 3.0).tolist() == [10, 6, 2]


def test_available_frames_needs_the_whole_window():
    f = FrameTable(np.arange(6), ["a", "a", "a", "b", "b", "b"], [0, 1, 2, 5, 6, 8], np.zeros((6, 2)), np.arange(6.0))
    # a: 0 1 2 -> only 1 has both neighbours; b: 5 6 _ 8 -> the gap at 7 leaves nobody with both
    assert available_frames(f, 1, 1).tolist() == [False, True, False, False, False, False]
    assert available_frames(f, 0, 1).tolist() == [True, True, False, True, False, False]


def test_make_split_whole_location():
    frames = table(road("A", 0.0, 0.0, 0), road("B", 2.0, 100.0, 100))
    s = make_split(frames)
    # A is walked first (chronological). Available A frames are x = 1..29; greedy at 3 m keeps every 4 m.
    assert s.database_ids.tolist() == [1, 5, 9, 13, 17, 21, 25, 29]
    # every B frame (x, 2) is within sqrt(2^2 + 2^2) = 2.83 m of a database frame, so B adds none.
    # queries: the non-database available frames, thinned at 9 m: A x = 2, then 12 (11 is exactly 9 m), 22;
    # B frames are then all within 9 m of those, e.g. (29, 2) to (22, 0) is sqrt(49 + 4) = 7.3 m.
    assert s.query_ids.tolist() == [2, 12, 22]
    np.testing.assert_array_equal(s.query_xy, [[2, 0], [12, 0], [22, 0]])


def test_make_split_by_traversal_and_by_time_agree():
    far = road("C", 100.0, 200.0, 200)  # no database frame near: its queries must be dropped
    frames = table(road("A", 0.0, 0.0, 0), road("B", 2.0, 100.0, 100), far)
    by_trav = make_split(frames, database_traversals=["A"], query_traversals=["B", "C"])
    by_time = make_split(frames, time_cutoff=50.0)
    # B available x = 1..29 thinned at 9 m: 1, 11 (10 m > 9), 21; ids are 100 + x. C is > 9 m from the database.
    assert by_trav.query_ids.tolist() == [101, 111, 121]
    for a, b in ((by_trav.database_ids, by_time.database_ids), (by_trav.query_ids, by_time.query_ids)):
        np.testing.assert_array_equal(a, b)


def test_make_split_ignores_input_row_order():
    frames = table(road("A", 0.0, 0.0, 0), road("B", 2.0, 100.0, 100))
    perm = np.random.default_rng(0).permutation(len(frames))
    shuffled = FrameTable(frames.ids[perm], frames.traversal[perm], frames.index[perm], frames.xy[perm], frames.timestamp[perm])
    a, b = make_split(frames), make_split(shuffled)
    np.testing.assert_array_equal(a.database_ids, b.database_ids)
    np.testing.assert_array_equal(a.query_ids, b.query_ids)


def test_frame_table_validation_names_the_field():
    with pytest.raises(ValueError, match="xy"):
        FrameTable(np.arange(2), ["a", "a"], [0, 1], np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="ids"):
        FrameTable(np.array([1, 1]), ["a", "a"], [0, 1], np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="db_spacing_m"):
        SplitConfig(db_spacing_m=0)


DAY_US = 86_400 * 1_000_000


def scene(location, name, order, day, y, first_idx, xs=range(0, 61)):
    xs = list(xs)
    return [
        NuScenesSample(
            info_idx=first_idx + j,
            location=location,
            scene=name,
            scene_order=order,
            timestamp_us=day * DAY_US + j * 500_000,
            xy=(float(x), y),
            has_prev=j > 0,
            has_next=j < len(xs) - 1,
        )
        for j, x in enumerate(xs)
    ]


def boston():
    return (
        scene("boston-seaport", "s0", 0, 0, 0.0, 0)
        + scene("boston-seaport", "s1", 1, 110, 1.0, 100)
        + scene("boston-seaport", "s2", 2, 120, -1.0, 200)
        + scene("boston-seaport", "s3", 3, 130, 1.5, 300)
        + scene("boston-seaport", "s4", 4, 140, 50.0, 400)  # a road 50 m away: it gets database frames of its own
        + scene("singapore-onenorth", "x", 5, 0, 0.0, 500)  # another location: ignored
    )


def test_nuscenes_boston_protocol():
    samples = boston()
    splits = nuscenes_splits(samples, "boston-seaport")
    assert sorted(splits) == ["test", "train", "val"]
    db = splits["train"].database_ids
    # the database is shared and built over the whole location in scene order: s0 first, available x = 1..59
    # every 4 m; s1/s2/s3 lie within 1.5 m of the road so add nothing; s4 (50 m away) adds its own frames.
    assert db[:15].tolist() == list(range(1, 60, 4))
    assert set(db[15:].tolist()) <= set(range(401, 460))
    for s in splits.values():
        np.testing.assert_array_equal(s.database_ids, db)
        assert not np.intersect1d(s.query_ids, db).size
        assert s.query_ids.size > 0
    # train queries come from day 0 (s0) only; val and test from the scenes of day >= 105 (s1..s4)
    assert np.all(splits["train"].query_ids < 100)
    later = np.concatenate([splits["val"].query_ids, splits["test"].query_ids])
    assert np.all((later >= 100) & (later < 500))
    assert not np.intersect1d(splits["val"].query_ids, splits["test"].query_ids).size
    # no edge frame (first or last of a scene) is ever used
    edges = {s.info_idx for s in samples if not (s.has_prev and s.has_next)}
    for s in splits.values():
        assert not edges & set(s.query_ids.tolist()) and not edges & set(s.database_ids.tolist())


def test_nuscenes_son_queries_are_filtered_too():
    # One SON scene, a frame every 2 m (x = 0, 2, ..., 60; info_idx = x / 2). Database: x = 2 (the first
    # available frame), then every 4 m: 6, 10, ... Every other frame (x = 4, 8, 12, ...) is 2 m from one.
    # Train queries thinned at 9 m: x = 4, 16 (12 m > 9), 28, 40, 52 -> info_idx 2, 8, 14, 20, 26.
    samples = scene("singapore-onenorth", "a", 0, 0, 0.0, 0, xs=range(0, 61, 2))
    kept = nuscenes_splits(samples, "singapore-onenorth")
    assert kept["train"].query_ids.tolist() == [2, 8, 14, 20, 26]
    # With a 1.5 m match radius every one of them (2 m from the database) must go: GSPR skipped this filter for
    # SON. (With the default radii the filter cannot bite when the database covers every available frame of the
    # location, since a non-database available frame is within db_spacing_m = 3 m of the database.)
    dropped = nuscenes_splits(samples, "singapore-onenorth", SplitConfig(query_db_radius_m=1.5))
    assert dropped["train"].query_ids.size == 0


def test_nuscenes_is_deterministic_and_independent_of_input_order():
    samples = boston()
    a = nuscenes_splits(samples, "boston-seaport")
    b = nuscenes_splits(list(reversed(samples)), "boston-seaport")
    for key in a:
        np.testing.assert_array_equal(a[key].query_ids, b[key].query_ids)
        np.testing.assert_array_equal(a[key].database_ids, b[key].database_ids)
    c = nuscenes_splits(samples, "boston-seaport", SplitConfig(seed=2))
    assert not np.array_equal(np.sort(c["val"].query_ids), np.sort(a["val"].query_ids))


def test_nuscenes_unknown_location():
    with pytest.raises(ValueError, match="location"):
        nuscenes_splits(boston(), "atlantis")
    with pytest.raises(ValueError, match="samples"):
        nuscenes_splits(boston(), "singapore-queenstown")


def test_split_roundtrip(tmp_path):
    s = make_split(table(road("A", 0.0, 0.0, 0), road("B", 2.0, 100.0, 100)), SplitConfig(db_spacing_m=2.0), name="x")
    s.to_json(tmp_path / "s.json")
    s.save_npz(tmp_path / "s.npz")
    for loaded in (Split.from_json(tmp_path / "s.json"), Split.load_npz(tmp_path / "s.npz")):
        assert loaded.name == "x" and loaded.config == s.config
        for field in ("database_ids", "database_xy", "query_ids", "query_xy"):
            np.testing.assert_array_equal(getattr(loaded, field), getattr(s, field))


def test_nuscenes_val_takes_a_quarter_of_the_later_candidates():
    # With thinning made inert (0.1 m; the closest later frames are s1/s3 at 0.5 m) every candidate survives.
    # Later candidates: s1, s2, s3 each give their 59 available frames (none joined the database: they are
    # within sqrt(2^2 + 1.5^2) = 2.5 m of s0's database), s4 gives 59 minus its own 15 database frames (x = 1,
    # 5, ..., 57): 3 * 59 + 44 = 221. Validation: int(221 * 0.25) = 55, test: 166.
    splits = nuscenes_splits(boston(), "boston-seaport", SplitConfig(query_spacing_m=0.1))
    assert splits["val"].num_queries == 55 and splits["test"].num_queries == 166
    assert splits["train"].num_database == 30
