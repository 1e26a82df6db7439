"""Checkpoint selection: pure functions over a scorer.

``checkpoints`` maps each policy to its saved checkpoints (anything with a ``step``: a dict with
``"step"`` or an object with ``.step``). A candidate is ``{policy: checkpoint}``. ``score`` takes a
batch of candidates and returns one validation score each (higher is better), so a caller can
evaluate a batch in parallel. Each strategy returns the chosen candidate and every evaluation it
asked for, in order (its cost). Ties go to the later checkpoint.

- ``coordinate`` (the paper's protocol for two-policy methods, appendix "Additional Implementation
  Details"): with the latest checkpoint of every other policy, evaluate all checkpoints of the
  first policy (acting) and keep the best; then, with that one, evaluate all checkpoints of the
  second (stabilizing); and so on. The pair evaluated in both phases is scored once.
- ``best`` (single-policy methods): evaluate every checkpoint, keep the best (= coordinate on one).
- ``full_grid``: every combination.
- ``latest``: the latest checkpoint of each policy, no evaluation.
"""
from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

Scorer = Callable[[list[dict[str, Any]]], Sequence[float]]


def step_of(c: Any) -> int:
    return int(c["step"] if isinstance(c, dict) else c.step)


def _key(cand: dict[str, Any]) -> tuple:
    return tuple(sorted((p, step_of(c)) for p, c in cand.items()))


@dataclass
class Evaluation:
    candidate: dict[str, Any]
    score: float
    phase: str


@dataclass
class Selection:
    strategy: str
    chosen: dict[str, Any]
    evaluations: list[Evaluation] = field(default_factory=list)

    @property
    def cost(self) -> int:
        return len(self.evaluations)

    @property
    def best_score(self) -> float | None:
        k = _key(self.chosen)
        return next((e.score for e in self.evaluations if _key(e.candidate) == k), None)


class _Memo:
    """Scores each distinct candidate once and keeps the evaluations in order."""

    def __init__(self, score: Scorer):
        self.score, self.cache, self.evals = score, {}, []

    def __call__(self, cands: list[dict], phase: str) -> list[float]:
        todo = [c for c in cands if _key(c) not in self.cache]
        uniq = list({_key(c): c for c in todo}.values())
        if uniq:
            got = list(self.score(uniq))
            if len(got) != len(uniq):
                raise ValueError(f"scorer returned {len(got)} scores for {len(uniq)} candidates")
            for c, s in zip(uniq, got):
                self.cache[_key(c)] = float(s)
                self.evals.append(Evaluation(candidate=c, score=float(s), phase=phase))
        return [self.cache[_key(c)] for c in cands]


def _check(checkpoints: dict[str, list]) -> dict[str, list]:
    if not checkpoints:
        raise ValueError("no policies to select checkpoints for")
    out = {}
    for p, lst in checkpoints.items():
        if not lst:
            raise ValueError(f"policy {p!r} has no checkpoints")
        out[p] = sorted(lst, key=step_of)
    return out


def _argmax(cands: list[dict], scores: list[float], order: list[str]) -> int:
    # highest score; ties: later checkpoints (compared in policy order)
    return max(range(len(cands)), key=lambda i: (scores[i], tuple(step_of(cands[i][p]) for p in order)))


def latest(checkpoints: dict[str, list], score: Scorer | None = None) -> Selection:
    ck = _check(checkpoints)
    return Selection("latest", {p: lst[-1] for p, lst in ck.items()})


def coordinate(checkpoints: dict[str, list], score: Scorer, order: Sequence[str] | None = None) -> Selection:
    ck = _check(checkpoints)
    order = list(order or ck)
    memo = _Memo(score)
    choice = {p: ck[p][-1] for p in order}
    for p in order:
        cands = [{**choice, p: c} for c in ck[p]]
        scores = memo(cands, phase=p)
        choice = cands[_argmax(cands, scores, order)]
    return Selection("coordinate", {p: choice[p] for p in order}, memo.evals)


def best(checkpoints: dict[str, list], score: Scorer) -> Selection:
    ck = _check(checkpoints)
    if len(ck) != 1:
        raise ValueError(f"'best' is for one policy; got {', '.join(ck)}")
    s = coordinate(ck, score)
    s.strategy = "best"
    return s


def full_grid(checkpoints: dict[str, list], score: Scorer, order: Sequence[str] | None = None) -> Selection:
    ck = _check(checkpoints)
    order = list(order or ck)
    memo = _Memo(score)
    cands = [dict(zip(order, combo)) for combo in itertools.product(*(ck[p] for p in order))]
    scores = memo(cands, phase="grid")
    return Selection("full_grid", cands[_argmax(cands, scores, order)], memo.evals)


STRATEGIES: dict[str, Callable[..., Selection]] = {
    "coordinate": coordinate, "best": best, "full_grid": full_grid, "latest": latest,
}


def select(strategy: str, checkpoints: dict[str, list], score: Scorer, order: Sequence[str] | None = None) -> Selection:
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown selection strategy {strategy!r}; known: {', '.join(STRATEGIES)}")
    if strategy in ("coordinate", "full_grid"):
        return STRATEGIES[strategy](checkpoints, score, order)
    return STRATEGIES[strategy](checkpoints, score)
