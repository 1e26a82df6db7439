"""Figures of a report (matplotlib's Agg canvas, no pyplot state), each written as PNG and PDF.

- :func:`plot_success_vs_demos`: test success against the number of demos, per task and method
  (from the ``sim-results`` cells).
- :func:`plot_success_vs_alpha`: success against a fixed alpha (variants ``alpha=<x>``), with
  the VLM-estimated alpha (variant ``auto_alpha``) as a dashed line.
- :func:`plot_checkpoint_curves`: the checkpoint search, validation success per checkpoint for
  the acting and the stabilizing policy of each cell.

Each returns the files it wrote, or an empty list when the data it needs is absent.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tasks.atomic import atomic_path

from .data import CHECKPOINT_COLUMNS
from .tables import METHOD_LABELS, TASK_NAMES

_ALPHA_VARIANT = re.compile(r"^alpha=([0-9]*\.?[0-9]+)$")


def _save(fig: Figure, stem: Path) -> list[Path]:
    """Write ``stem``.png and ``stem``.pdf, each under a temporary name then renamed."""
    FigureCanvasAgg(fig)
    stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in ("png", "pdf"):
        final = stem.with_suffix(f".{ext}")
        with atomic_path(final, suffix=f".{ext}") as tmp:
            fig.savefig(tmp, format=ext, dpi=120, bbox_inches="tight")
        written.append(final)
    return written


def _grid(n: int, *, width: float = 3.6, height: float = 3.0) -> tuple[Figure, list[Axes]]:
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(width * cols, height * rows))
    axes = [fig.add_subplot(rows, cols, i + 1) for i in range(n)]
    return fig, axes


def _method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def plot_success_vs_demos(agg: pd.DataFrame, stem: Path, *, table: str = "sim-results") -> list[Path]:
    """Success against demos, one panel per task, one line per method (needs 2+ demo counts)."""
    data = agg[(agg["table"] == table) & (agg["variant"] == "")]
    if data.empty or data["demos"].nunique() < 2:
        return []
    tasks = list(dict.fromkeys(data["task"]))
    colors = {m: f"C{i % 10}" for i, m in enumerate(dict.fromkeys(data["method"]))}
    fig, axes = _grid(len(tasks))
    demos = sorted(int(d) for d in data["demos"].unique())
    for ax, task in zip(axes, tasks, strict=True):
        for method, g in data[data["task"] == task].groupby("method", sort=False):
            g = g.sort_values("demos")
            err = g["std"] if g["std"].notna().any() else None
            ax.errorbar(g["demos"], g["mean"], yerr=err, marker="o", capsize=3,
                        color=colors[method], label=_method_label(str(method)))
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(demos, [str(d) for d in demos])
        ax.set_ylim(0, 100)
        ax.set_title(TASK_NAMES.get(task, task))
        ax.set_xlabel("training demonstrations")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.tight_layout()
    return _save(fig, stem)


def plot_success_vs_alpha(agg: pd.DataFrame, stem: Path) -> list[Path]:
    """Success against alpha per (method, task, demos); auto-alpha as a dashed line."""
    alpha = agg["variant"].astype(str).str.extract(_ALPHA_VARIANT, expand=False).astype(float)
    fixed = agg.assign(alpha=alpha)[alpha.notna()]
    if fixed.empty:
        return []
    auto = agg[agg["variant"] == "auto_alpha"]
    keys = list(dict.fromkeys(zip(fixed["task"], fixed["demos"], strict=True)))
    colors = {m: f"C{i % 10}" for i, m in enumerate(dict.fromkeys(fixed["method"]))}
    fig, axes = _grid(len(keys))
    for ax, (task, demos) in zip(axes, keys, strict=True):
        panel = fixed[(fixed["task"] == task) & (fixed["demos"] == demos)]
        for method, g in panel.groupby("method", sort=False):
            g = g.groupby("alpha", as_index=False).agg(mean=("mean", "mean"), std=("std", "mean"))
            err = g["std"] if g["std"].notna().any() else None
            ax.errorbar(g["alpha"], g["mean"], yerr=err, marker="o", capsize=3,
                        color=colors[method], label=_method_label(str(method)))
            a = auto[(auto["task"] == task) & (auto["demos"] == demos) & (auto["method"] == method)]
            if len(a):
                ax.axhline(float(a["mean"].mean()), linestyle="--", color=colors[method],
                           label=f"{_method_label(str(method))}, auto $\\alpha$")
        ax.set_ylim(0, 100)
        ax.set_title(f"{TASK_NAMES.get(task, task)}, {demos} demos")
        ax.set_xlabel(r"$\alpha$")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(fig, stem)


def plot_checkpoint_curves(ckpt: pd.DataFrame, stem: Path) -> list[Path]:
    """Validation success per checkpoint, one panel per cell, acting and stabilizing lines.

    ``ckpt`` has the columns ``cell, policy (acting|stabilizing), checkpoint_step, success``;
    repeated (cell, policy, step) rows are averaged. The best checkpoint of each line is starred.
    """
    missing = [c for c in CHECKPOINT_COLUMNS if c not in ckpt.columns]
    if missing:
        raise ValueError(f"checkpoint frame lacks columns: {', '.join(missing)}")
    if ckpt.empty:
        return []
    data = ckpt.groupby(["cell", "policy", "checkpoint_step"], as_index=False, sort=False)["success"].mean()
    cells = list(dict.fromkeys(data["cell"]))
    fig, axes = _grid(len(cells), width=4.0)
    for ax, cell in zip(axes, cells, strict=True):
        for policy in ("acting", "stabilizing"):
            g = data[(data["cell"] == cell) & (data["policy"] == policy)].sort_values("checkpoint_step")
            if g.empty:
                continue
            line, = ax.plot(g["checkpoint_step"], g["success"], marker=".", label=policy)
            top = g.loc[g["success"].idxmax()]
            ax.plot([top["checkpoint_step"]], [top["success"]], marker="*", markersize=12,
                    color=line.get_color(), linestyle="none")
        ax.set_ylim(0, 100)
        ax.set_title(str(cell), fontsize="small")
        ax.set_xlabel("checkpoint step")
        ax.set_ylabel("validation success (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(fig, stem)
