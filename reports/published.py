"""The paper's published numbers as the long-form frame of :mod:`reports.data`.

``reports/paper/published_results.yaml`` holds the paper's numbers (its header names the source)
and ``reports/paper/published_tables.yaml`` the layout of its Tables 1-5, as read off its LaTeX
source. :func:`load_paper` reads the numbers into one row per cell (``seed`` None, ``n_seeds`` the
seeds the paper averaged), :func:`paper_hyperparameters` its hyperparameter table's values.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from .data import APPENDIX_DEMOS, LONG_COLUMNS, ReportInputError

#: the paper's published facts, kept in the repository (package data of ``reports``): its numbers,
#: and the layout of its tables (what ``report --paper`` must reproduce; read by the tests)
PAPER_DIR = Path(__file__).resolve().parent / "paper"


def default_paper_path() -> Path:
    """``reports/paper/published_results.yaml``: the paper's numbers (its header names the source)."""
    return PAPER_DIR / "published_results.yaml"


def default_paper_tables_path() -> Path:
    """``reports/paper/published_tables.yaml``: the layout of the paper's Tables 1-5 (header lines,
    spans, rules, rows, bold cells, shaded rows) as read off its LaTeX source."""
    return PAPER_DIR / "published_tables.yaml"


def read_paper_yaml(path: Path | str | None = None) -> dict[str, Any]:
    p = Path(path) if path is not None else default_paper_path()
    if not p.is_file():
        raise ReportInputError(f"paper results not found: {p}")
    with p.open() as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ReportInputError(f"paper results {p} is not a mapping")
    return data


def _row(table: str, method: str, task: str, demos: int, variant: str, success: float | None,
         n_seeds: int) -> dict[str, Any] | None:
    if success is None:  # null in the YAML: not run ("-" in the paper)
        return None
    return {
        "table": table, "method": method, "task": task, "demos": int(demos), "variant": variant,
        "seed": None, "success": float(success), "n_seeds": int(n_seeds), "detector": None,
        "n_seeds_asked": int(n_seeds),
    }


def _paper_rows(doc: Mapping[str, Any]) -> Iterable[dict[str, Any] | None]:
    sim = doc["sim_results"]
    for method, per_task in sim["rows"].items():
        for task in sim["tasks"]:
            for demos, value in zip(sim["demos"], per_task[task], strict=True):
                yield _row("sim-results", method, task, demos, "", value, sim["seeds"])

    abl = doc["ablations"]
    for method, value in abl["rows"].items():
        yield _row("abl-results", method, abl["task"], abl["demos"], "", value, abl["seeds"])

    multi = doc["multi_task"]
    for method, per_task in multi["rows"].items():
        for task, value in per_task.items():
            yield _row("multi-task-results", method, task, multi["demos"], "", value, multi["seeds"])

    actdp = doc["act_dp_ablation"]
    for method, per_task in actdp["rows"].items():
        for task, values in per_task.items():
            for variant, value in zip(actdp["variants"], values, strict=True):
                yield _row("ablation_act_diffusion", method, task, actdp["demos"], variant, value,
                           actdp["seeds"])

    app = doc["appendix_experiments"]
    auto = app["auto_alpha"]
    yield _row("auto-alpha", "voxact_b", "open_drawer", APPENDIX_DEMOS, "", auto["predefined_alpha"],
               auto["seeds"])
    yield _row("auto-alpha", "voxact_b", "open_drawer", APPENDIX_DEMOS, "auto_alpha",
               auto["estimated_alpha"], auto["seeds"])
    new = app["new_appearances"]
    for task, per_method in new.items():
        if task == "seeds":
            continue
        for method, value in per_method.items():
            yield _row("new-appearances", method, task, APPENDIX_DEMOS, "new_appearance", value,
                       new["seeds"])
    cam = app["single_camera"]
    yield _row("single-camera", "voxact_b", "open_drawer", APPENDIX_DEMOS, "single_camera",
               cam["front_only"], cam["seeds"])
    yield _row("single-camera", "voxact_b", "open_drawer", APPENDIX_DEMOS, "",
               cam["front_and_wrists"], cam["seeds"])


def load_paper(path: Path | str | None = None) -> pd.DataFrame:
    """The paper's numbers (published_results.yaml) as the long-form frame, one row per cell.

    Cells the paper did not run (null) have no row. ``seed`` is None and ``n_seeds`` holds the
    number of training seeds the paper averaged.
    """
    doc = read_paper_yaml(path)
    try:
        rows = [r for r in _paper_rows(doc) if r is not None]
    except (KeyError, TypeError, ValueError) as exc:
        raise ReportInputError(f"paper results are not in the expected layout: {exc!r}") from exc
    df = pd.DataFrame(rows, columns=list(LONG_COLUMNS))
    df["seed"] = df["seed"].astype(object)
    return df


def paper_hyperparameters(path: Path | str | None = None) -> dict[str, dict[str, Any]]:
    """The ``hyperparameters`` section of the YAML: method -> {parameter: value}."""
    doc = read_paper_yaml(path)
    return {str(m): dict(cfg) for m, cfg in doc.get("hyperparameters", {}).items()}
