"""Episode outcomes as the harness records them: each test episode's ``failure`` ("success" or a
cause), the outcome counts and waypoint misses that the store writes into results.parquet's
``failures`` and ``waypoint_miss`` columns.

The results schema itself (columns, table ids, versions) is ``reports/schema.py``, owned by the
reports that read it; the store imports it to write. :data:`FAILURE_CAUSES` is computed when first
read (it imports every task class), so importing this module loads no task and no simulator.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from functools import cache

#: an episode's outcome (``record["episodes"][i]["failure"]``): "success" or a cause
SUCCESS = "success"
UNKNOWN = "unknown"     # an episode recorded before outcomes were, and not successful


@cache
def failure_causes() -> tuple[str, ...]:
    """"success", the executor's motion failures, then every task's unmet conditions."""
    from tasks.executor import MOTION_FAILURES
    from tasks.registry import task_classes
    out = [SUCCESS, *MOTION_FAILURES]
    for cls in task_classes().values():
        out += [c for c in cls.causes if c not in out]
    return tuple(out)


def __getattr__(name: str):
    if name == "FAILURE_CAUSES":     # every episode outcome a record may hold: failure_causes()
        return failure_causes()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def episode_outcome(episode: Mapping) -> str:
    """An episode's ``failure`` entry; for records without one, "success" when it succeeded, else
    "unknown"."""
    f = episode.get("failure")
    if f:
        return str(f)
    return SUCCESS if episode.get("success") else UNKNOWN


def failure_counts(episodes: Iterable[Mapping]) -> dict[str, int]:
    """Outcome -> episodes, "success" first, then the causes by count (ties by name)."""
    counts: dict[str, int] = {}
    for e in episodes:
        k = episode_outcome(e)
        counts[k] = counts.get(k, 0) + 1
    order = sorted(counts, key=lambda k: (k != SUCCESS, -counts[k], k))
    return {k: counts[k] for k in order}


def failures_json(episodes: Iterable[Mapping]) -> str:
    return json.dumps(failure_counts(episodes), sort_keys=True)


def waypoint_miss_summary(episodes: Iterable[Mapping]) -> dict[str, list[float]]:
    """Per role ("acting", "stabilizing"), per expert waypoint in the expert's order: the median
    over the episodes of the distance in metres (``record["episodes"][i]["waypoint_miss"]``,
    ``tasks.env.BimanualEnv.waypoint_miss``). Empty for records made before it."""
    import statistics
    per: dict[str, list[list[float]]] = {}
    for e in episodes:
        for role, dists in (e.get("waypoint_miss") or {}).items():
            if dists:
                per.setdefault(role, []).append([float(d) for d in dists])
    return {role: [round(statistics.median(col), 4) for col in zip(*rows)] for role, rows in sorted(per.items())}


def waypoint_miss_json(episodes: Iterable[Mapping]) -> str:
    got = waypoint_miss_summary(episodes)
    return json.dumps(got, sort_keys=True) if got else ""
