"""Small text helpers shared by the driver and the commands."""
from __future__ import annotations


def fmt_duration(s: float | None) -> str:
    """``3h05m``, ``4m07s``, ``12s``; ``?`` for None."""
    if s is None:
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def parse_duration(text: str) -> float:
    """Seconds of ``2h30m``, ``90m``, ``45s``, ``1h``, ``3600`` (plain seconds); ValueError else."""
    import re
    t = text.strip().lower()
    if re.fullmatch(r"\d+(\.\d+)?", t):
        return float(t)
    m = re.fullmatch(r"(?:(\d+)h)?(?:(\d+)m)?(?:(\d+)s)?", t)
    if not t or m is None or not any(m.groups()):
        raise ValueError(f"not a duration: {text!r} (e.g. 2h30m, 90m, 45s)")
    h, mi, se = (int(g or 0) for g in m.groups())
    return float(h * 3600 + mi * 60 + se)
