"""The hyperparameter table's values, read from the methods' ``paper`` profiles (the single source:
the table is rendered from the code, never retyped). Keys are the report's row keys."""
from __future__ import annotations

from typing import Any

TABLE_METHODS = ("act", "diffusion_policy")   # the baselines the paper's table lists


def row_key(label: str) -> str | None:
    from reports.tables import HPARAM_LABELS
    plain = {v.replace("\\#", "#"): k for k, v in HPARAM_LABELS.items()}
    return plain.get(label)


def paper_hyperparameters() -> dict[str, dict[str, Any]]:
    from methods.runner import get_runner
    out: dict[str, dict[str, Any]] = {}
    for name in TABLE_METHODS:
        cls = get_runner(name)
        cfg = cls(profile="paper").config
        rows = {}
        for label, fieldname in cls.config_cls.TABLE_ROWS.items():
            key = row_key(label)
            if key is None:
                raise KeyError(f"{name}: table row {label!r} has no report key")
            rows[key] = getattr(cfg, fieldname)
        out[name] = rows
    return out


def method_labels() -> dict[str, str]:
    """Every registered method's report label (``Runner.label``): the reports name rows with it."""
    from methods.runner import REGISTRY, known_methods
    known_methods()          # imports every method package, so that each has registered
    return {name: cls.label or name for name, cls in REGISTRY.items()}
