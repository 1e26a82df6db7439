"""The hyperparameter table's values, read from the methods' ``paper`` profiles (the single source:
the table is rendered from the code, never retyped), and the fields a run's values are read from
in its records. Keys are the report's row keys."""
from __future__ import annotations

from typing import Any



def table_methods() -> list[str]:
    """The methods in the paper's hyperparameter table: those whose config class declares the
    table's rows (``TABLE_ROWS``) itself (ACT's and Diffusion Policy's; a variant that inherits
    its parent's config rows, the diffusion transformer, has no column of its own)."""
    from methods.runner import get_runner, known_methods
    return [n for n in known_methods() if "TABLE_ROWS" in vars(get_runner(n).config_cls)]


def row_key(label: str) -> str | None:
    from reports.hparam_table import HPARAM_LABELS
    plain = {v.replace("\\#", "#"): k for k, v in HPARAM_LABELS.items()}
    return plain.get(label)


def hyperparameter_fields() -> dict[str, dict[str, str]]:
    """method -> {row key: the configuration field it is read from} (``TABLE_ROWS``): the report
    reads a run's values from its records' resolved configurations with it."""
    from methods.runner import get_runner
    out: dict[str, dict[str, str]] = {}
    for name in table_methods():
        rows = {}
        for label, fieldname in get_runner(name).config_cls.TABLE_ROWS.items():
            key = row_key(label)
            if key is None:
                raise KeyError(f"{name}: table row {label!r} has no report key")
            rows[key] = fieldname
        out[name] = rows
    return out


def paper_hyperparameters() -> dict[str, dict[str, Any]]:
    from methods.runner import get_runner
    return {name: {key: getattr(get_runner(name)(profile="paper").config, field) for key, field in rows.items()}
            for name, rows in hyperparameter_fields().items()}


def paper_profiles() -> dict[str, dict[str, Any]]:
    """Every registered runner that trains -> its ``paper`` profile's configuration: the report's
    captions set the paper profile's training steps beside the measured profile's."""
    from methods.runner import REGISTRY, known_methods
    known_methods()
    return {name: cls(profile="paper").config.to_dict() for name, cls in REGISTRY.items() if cls.trains()}


def method_labels() -> dict[str, str]:
    """Every registered method's report label (``Runner.label``): the reports name rows with it."""
    from methods.runner import REGISTRY, known_methods
    known_methods()          # imports every method package, so that each has registered
    return {name: cls.label or name for name, cls in REGISTRY.items()}
