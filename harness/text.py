"""Small text helpers shared by the driver and the commands."""
from __future__ import annotations


def fmt_duration(s: float | None) -> str:
    """``3h05m``, ``4m07s``, ``12s``; ``?`` for None."""
    if s is None:
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")
