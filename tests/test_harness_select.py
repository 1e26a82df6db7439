"""Checkpoint selection strategies on fake scorers with known optima (pure functions, no Ray)."""
from __future__ import annotations

import itertools

import pytest

from harness.evaluation import select as S


def ckpts(n: int, policy: str) -> list[dict]:
    return [{"policy": policy, "step": 1000 * (i + 1)} for i in range(n)]


def table_scorer(table):
    """Scores a candidate by table[acting step index][stabilizing step index]; counts calls."""
    calls = []

    def score(batch):
        calls.append(len(batch))
        return [table[c["acting"]["step"] // 1000 - 1][c["stabilizing"]["step"] // 1000 - 1] for c in batch]
    return score, calls


# rows: acting checkpoint, columns: stabilizing checkpoint; the last column is the latest stabilizing
TABLE = [
    [0.10, 0.20, 0.30, 0.20],
    [0.30, 0.50, 0.90, 0.60],    # acting #2 is best with the latest stabilizing (0.60)
    [0.20, 0.10, 0.40, 0.50],
]


def test_coordinate_picks_the_known_pair_and_counts_its_cost():
    score, calls = table_scorer(TABLE)
    sel = S.coordinate({"acting": ckpts(3, "acting"), "stabilizing": ckpts(4, "stabilizing")}, score)
    assert sel.chosen["acting"]["step"] == 2000 and sel.chosen["stabilizing"]["step"] == 3000
    assert sel.best_score == pytest.approx(0.90)
    # 3 acting with the latest stabilizing, then 4 stabilizing with the best acting, one pair shared
    assert sel.cost == 3 + 4 - 1
    assert [e.phase for e in sel.evaluations] == ["acting"] * 3 + ["stabilizing"] * 3
    assert calls == [3, 3]          # batches: each phase evaluated as one parallel batch


def test_full_grid_finds_the_global_optimum_coordinate_may_not():
    table = [[0.1, 0.5], [0.95, 0.0], [0.2, 0.3]]   # the optimum (acting 2, stabilizing 1) is poor with the latest
    score, _ = table_scorer(table)
    grid = S.full_grid({"acting": ckpts(3, "acting"), "stabilizing": ckpts(2, "stabilizing")}, score)
    assert (grid.chosen["acting"]["step"], grid.chosen["stabilizing"]["step"]) == (2000, 1000)
    assert grid.cost == 6
    coord = S.coordinate({"acting": ckpts(3, "acting"), "stabilizing": ckpts(2, "stabilizing")}, score)
    assert coord.cost == 3 + 2 - 1
    assert (coord.chosen["acting"]["step"], coord.chosen["stabilizing"]["step"]) == (1000, 2000)
    assert coord.best_score == pytest.approx(0.5) and coord.best_score < grid.best_score


def test_latest_evaluates_nothing():
    sel = S.latest({"acting": ckpts(3, "acting"), "stabilizing": ckpts(2, "stabilizing")})
    assert sel.cost == 0 and sel.chosen["acting"]["step"] == 3000 and sel.chosen["stabilizing"]["step"] == 2000


def test_best_single_policy_and_ties_go_to_the_later_checkpoint():
    scores = {1000: 0.4, 2000: 0.8, 3000: 0.8, 4000: 0.1}
    sel = S.best({"policy": ckpts(4, "policy")}, lambda b: [scores[c["policy"]["step"]] for c in b])
    assert sel.chosen["policy"]["step"] == 3000 and sel.cost == 4
    with pytest.raises(ValueError):
        S.best({"acting": ckpts(2, "acting"), "stabilizing": ckpts(2, "stabilizing")}, lambda b: [0] * len(b))


def test_every_candidate_is_scored_once_and_random_tables_agree_with_brute_force():
    import random
    rng = random.Random(0)
    for _ in range(20):
        na, ns = rng.randint(1, 5), rng.randint(1, 5)
        table = [[rng.random() for _ in range(ns)] for _ in range(na)]
        seen = []

        def score(batch):
            seen.extend((c["acting"]["step"], c["stabilizing"]["step"]) for c in batch)
            return [table[c["acting"]["step"] // 1000 - 1][c["stabilizing"]["step"] // 1000 - 1] for c in batch]
        sel = S.coordinate({"acting": ckpts(na, "acting"), "stabilizing": ckpts(ns, "stabilizing")}, score)
        assert len(seen) == len(set(seen)) == sel.cost == na + ns - 1
        a = max(range(na), key=lambda i: (table[i][-1], i))
        s = max(range(ns), key=lambda j: (table[a][j], j))
        assert (sel.chosen["acting"]["step"], sel.chosen["stabilizing"]["step"]) == (1000 * (a + 1), 1000 * (s + 1))
        g = S.full_grid({"acting": ckpts(na, "acting"), "stabilizing": ckpts(ns, "stabilizing")}, score)
        best = max(itertools.product(range(na), range(ns)), key=lambda p: table[p[0]][p[1]])
        assert g.best_score == pytest.approx(table[best[0]][best[1]])


def test_bad_inputs():
    with pytest.raises(ValueError):
        S.coordinate({"acting": []}, lambda b: [])
    with pytest.raises(ValueError):
        S.select("nope", {"p": ckpts(1, "p")}, lambda b: [0])
    with pytest.raises(ValueError):
        S.coordinate({"p": ckpts(2, "p")}, lambda b: [0.0])     # wrong number of scores
