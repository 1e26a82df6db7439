"""RRT-Connect in joint space over PyBullet collision checks, with shortcut smoothing.

Used by the executor when an action's ``collide`` flag asks for a collision-free path. Collision
checks set the arm's joints in the live simulation inside a save/restore bracket, so planning
leaves the world exactly as it found it.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tasks.robot import LOWER, UPPER


def _steer(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    d = b - a
    n = float(np.linalg.norm(d))
    return b.copy() if n <= step else a + d * (step / n)


def _edge_free(a, b, free: Callable[[np.ndarray], bool], res: float) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / res)) + 1)
    return all(free(a + (b - a) * t) for t in np.linspace(0.0, 1.0, n)[1:])


def rrt_connect(start, goal, free: Callable[[np.ndarray], bool], rng: np.random.Generator,
                step: float = 0.15, res: float = 0.04, max_iters: int = 1500,
                lower=LOWER, upper=UPPER, time_budget: float = 2.0) -> list[np.ndarray] | None:
    """Returns a list of configurations from start to goal, or None when no path was found within
    ``max_iters`` iterations or ``time_budget`` seconds."""
    import time
    deadline = time.perf_counter() + time_budget
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if not free(start) or not free(goal):
        return None
    if _edge_free(start, goal, free, res):
        return [start, goal]
    trees = [([start], [-1]), ([goal], [-1])]

    def nearest(tree, q):
        nodes = np.asarray(tree[0])
        return int(np.argmin(np.linalg.norm(nodes - q, axis=1)))

    def extend(tree, q) -> tuple[str, int]:
        i = nearest(tree, q)
        new = _steer(tree[0][i], q, step)
        if not _edge_free(tree[0][i], new, free, res):
            return "trapped", -1
        tree[0].append(new)
        tree[1].append(i)
        return ("reached" if np.allclose(new, q) else "advanced"), len(tree[0]) - 1

    def connect(tree, q) -> tuple[str, int]:
        while True:
            status, idx = extend(tree, q)
            if status != "advanced":
                return status, idx

    def path_to(tree, idx):
        out = []
        while idx != -1:
            out.append(tree[0][idx])
            idx = tree[1][idx]
        return out[::-1]

    for it in range(max_iters):
        if time.perf_counter() > deadline:
            return None
        a, b = trees[it % 2], trees[(it + 1) % 2]
        q_rand = rng.uniform(lower, upper)
        status, ia = extend(a, q_rand)
        if status == "trapped":
            continue
        status, ib = connect(b, a[0][ia])
        if status == "reached":
            pa, pb_ = path_to(a, ia), path_to(b, ib)
            path = pa + pb_[::-1] if it % 2 == 0 else pb_ + pa[::-1]
            return shortcut(path, free, rng, res)
    return None


def shortcut(path: list[np.ndarray], free, rng: np.random.Generator, res: float, iters: int = 60) -> list[np.ndarray]:
    path = list(path)
    for _ in range(iters):
        if len(path) <= 2:
            break
        i, j = sorted(rng.choice(len(path), 2, replace=False))
        if j - i < 2:
            continue
        if _edge_free(path[i], path[j], free, res):
            path = path[: i + 1] + path[j:]
    return path
