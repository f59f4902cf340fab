import numpy as np
import pytest

from gspr.eval.metrics import EvalConfig, evaluate_method, max_f1, one_percent_n, recall_at_n, search_topk

# Database: five places on the x axis, rows 0..4 at x = 0, 10, 20, 30, 40.
DB = np.array([[0.0, 0], [10, 0], [20, 0], [30, 0], [40, 0]])
# q0 at x = 0.5: true at 9 m = {row 0 (0.5 m)}; at 18 m = {0, 1 (9.5 m)}.
# q1 at x = 25: true at 9 m = {2, 3 (5 m each)}; at 18 m = {1, 2, 3, 4 (15 m)}.
# q2 at x = 100: nothing within 18 m (nearest is 60 m).
Q = np.array([[0.5, 0], [25, 0], [100, 0]])
RANKED = np.array(
    [
        [1, 0, 2, 3, 4],  # 9 m: first true row (0) at rank 1; 18 m: row 1 (9.5 m) at rank 0
        [4, 0, 1, 3, 2],  # 9 m: first true row (3) at rank 3; 18 m: row 4 (15 m) at rank 0
        [0, 1, 2, 3, 4],  # never
    ]
)


def test_recall_at_n_by_hand():
    r = recall_at_n(Q, DB, RANKED, radii=(9, 18), ns=(1, 2, 5))
    assert r.first_hit_rank[9.0].tolist() == [1, 3, -1]
    assert r.first_hit_rank[18.0].tolist() == [0, 0, -1]
    # 9 m: AR@1 = 0/3; AR@2 = 1/3 (q0); AR@5 = 2/3 (q0, q1)
    assert r.recall_at(1, 9) == 0.0
    assert r.recall_at(2, 9) == pytest.approx(100 / 3)
    assert r.recall_at(5, 9) == pytest.approx(200 / 3)
    # 18 m: AR@1 = 2/3 already
    assert r.recall_at(1, 18) == pytest.approx(200 / 3)
    # 1 % of 5 database places rounds to 0 -> N = 1, so AR@1% = AR@1
    assert r.one_percent_n == 1 and r.recall_one_percent(18) == r.recall_at(1, 18)
    # q2 has no database place within either radius
    assert r.has_match(9).tolist() == [True, True, False] and r.has_match(18).sum() == 2
    # the curve: first hits at ranks 1 and 3 -> cumulative 0, 1/3, 1/3, 2/3, 2/3
    n, curve = r.curve(9)
    assert n.tolist() == [1, 2, 3, 4, 5]
    np.testing.assert_allclose(curve, [0, 100 / 3, 100 / 3, 200 / 3, 200 / 3])
    d = r.to_dict()
    assert d["recall"]["9"]["5"] == pytest.approx(200 / 3) and d["queries_with_match"]["18"] == 2


def test_recall_radius_is_inclusive_and_padding_is_a_miss():
    # q0 is exactly 9 m from row 1 -> a hit at 9 m; a padded (-1) list never hits
    r = recall_at_n(np.array([[19.0, 0], [0, 0]]), DB, np.array([[1, -1], [-1, -1]]), radii=(9,), ns=(1,))
    assert r.first_hit_rank[9.0].tolist() == [0, -1]


def test_lists_holding_the_whole_database_determine_every_n():
    # 5 database places, lists of all 5: AR@20 is AR@5; lists of 2 cannot tell AR@5
    r = recall_at_n(Q, DB, RANKED, radii=(9,), ns=(1, 20))
    assert r.recall_at(20) == r.recall_at(5) == pytest.approx(200 / 3)
    short = recall_at_n(Q, DB, RANKED[:, :2], radii=(9,), ns=(1, 2))
    assert not short.covers(5)
    with pytest.raises(ValueError, match="AR@5"):
        short.recall_at(5)


def test_recall_input_checks():
    with pytest.raises(ValueError, match="ranked_db_indices"):
        recall_at_n(Q, DB, RANKED[:, :2], ns=(1, 5))  # K = 2 < N = 5
    with pytest.raises(ValueError, match="ranked_db_indices"):
        recall_at_n(Q, DB, RANKED + 1)  # row 5 does not exist
    with pytest.raises(ValueError, match="query_xy"):
        recall_at_n(Q[:, :1], DB, RANKED)
    big_db = np.zeros((250, 2))
    # 1 % N = round(n / 100) with Python's round-half-to-even (as PointNetVLAD): 2.5 -> 2, 0.49 -> 0 -> 1
    assert one_percent_n(250) == 2 and one_percent_n(49) == 1 and one_percent_n(10_000) == 100
    with pytest.raises(ValueError, match="ranked_db_indices"):
        recall_at_n(Q[:1], big_db, np.zeros((1, 1), int), ns=(1,))  # AR@1% needs N = 2 > K = 1


def test_max_f1_by_hand():
    d = np.array([0.1, 0.2, 0.3, 0.4])
    ok = np.array([True, False, True, True])
    r = max_f1(d, ok, thresholds=d)
    # every query has a true place, so every rejected query is an FN; an accepted wrong top-1 is an FP:
    # tau .1: TP 1 FP 0 FN 3 -> P 1,   R 1/4 -> F1 2(1/4)/(5/4)     = 0.4
    # tau .2: TP 1 FP 1 FN 2 -> P 1/2, R 1/3 -> F1 2(1/6)/(5/6)     = 0.4
    # tau .3: TP 2 FP 1 FN 1 -> P 2/3, R 2/3 -> F1                   = 2/3
    # tau .4: TP 3 FP 1 FN 0 -> P 3/4, R 1   -> F1 2(3/4)/(7/4)     = 6/7
    np.testing.assert_allclose(r.precisions, [1, 1 / 2, 2 / 3, 3 / 4])
    np.testing.assert_allclose(r.recalls, [1 / 4, 1 / 3, 2 / 3, 1])
    assert r.f1 == pytest.approx(6 / 7) and r.threshold == 0.4 and r.precision == 0.75


def test_max_f1_gspr_rule_differs():
    d = np.array([0.1, 0.2, 0.3, 0.4])
    ok = np.array([True, True, False, False])
    # usual rule: tau .1: TP 1 FN 3 -> P 1, R 1/4 -> 0.4; tau .2: TP 2 FN 2 -> P 1, R 1/2 -> 2/3;
    # tau .3: TP 2 FP 1 FN 1 -> P 2/3, R 2/3 -> 2/3; tau .4: TP 2 FP 2 FN 0 -> P 1/2, R 1 -> 2/3
    assert max_f1(d, ok, thresholds=d).f1 == pytest.approx(2 / 3)
    # GSPR test.py: a rejected query is an FN only if its top-1 was right, else a TN.
    # tau .2: TP 2 FP 0, rejected q3 and q4 are wrong -> FN 0 -> P 1, R 1 -> F1 1
    g = max_f1(d, ok, thresholds=d, has_match=ok)
    np.testing.assert_allclose(g.recalls, [1 / 2, 1, 1, 1])
    assert g.f1 == 1.0 and g.threshold == 0.2


def test_max_f1_queries_without_a_match_are_true_negatives():
    # q2 has no true place: rejecting it is a TN, accepting it an FP
    d, ok, match = np.array([0.1, 0.5, 0.9]), np.array([True, True, False]), np.array([True, True, False])
    r = max_f1(d, ok, thresholds=np.array([0.5, 0.9]), has_match=match)
    # tau .5: TP 2 FP 0 FN 0 -> F1 1; tau .9: TP 2 FP 1 -> P 2/3, R 1 -> 0.8
    np.testing.assert_allclose(r.precisions, [1, 2 / 3])
    assert r.f1 == 1.0 and r.threshold == 0.5
    assert max_f1(d, ok).thresholds.size == 1000
    with pytest.raises(ValueError, match="has_match"):
        max_f1(d, ok, has_match=np.array([False, True, False]))


def test_search_topk_matches_brute_force():
    rng = np.random.default_rng(0)
    db, q = rng.standard_normal((200, 16)), rng.standard_normal((7, 16))
    rows, dist = search_topk(db, q, 5)
    ref = np.argsort(((q[:, None] - db[None]) ** 2).sum(-1), axis=1)[:, :5]
    np.testing.assert_array_equal(rows, ref)
    rows, _ = search_topk(db[:3], q, 5)
    assert np.all(rows[:, 3:] == -1)


def test_evaluate_method_combines_recall_and_f1():
    dist = np.tile(np.arange(5.0), (3, 1))
    m = evaluate_method("toy", Q, DB, RANKED, dist, EvalConfig(ns=(1, 5), top_k=5))
    assert m.recall.recall_at(5, 9) == pytest.approx(200 / 3)
    # top-1 is correct for nobody at 9 m, so F1 is 0
    assert m.f1 is not None and m.f1.f1 == 0.0
    assert m.to_dict()["f1"]["radius_m"] == 9.0
