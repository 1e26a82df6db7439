"""Figures of a report (matplotlib's Agg canvas, no pyplot state), each written as PNG and PDF.

- :func:`plot_success_vs_demos`: test success against the number of demos, per task and method
  (from the ``sim-results`` cells), with error bars over seeds where there are several.
- :func:`plot_success_vs_alpha`: success against a fixed alpha (variants ``alpha=<x>``), with
  the VLM-estimated alpha (variant ``auto_alpha``) as a dashed line.
- :func:`plot_checkpoint_curves`: the checkpoint search, validation success per checkpoint for
  every policy of each cell (acting and stabilizing, left and right, or the one policy), the
  checkpoint the test used marked.

The reference methods (:data:`reports.data.REFERENCE_METHODS`: the scripted expert and noop, not in
the paper) are grey horizontal lines on the panels of their task, labelled as references.
Methods that share a value stay visible: each has its own marker, and in the success-vs-demos
panels a small horizontal offset; the y axis leaves a margin beyond 0 and 100.

Each ``plot_*`` returns the files it wrote, or an empty list when the data it needs is absent;
each ``*_figure`` builds the same figure without writing it (None without data).
"""
from __future__ import annotations

from collections.abc import Mapping

import math
import re
from pathlib import Path

import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from tasks.atomic import atomic_path

from .data import CHECKPOINT_COLUMNS, REFERENCE_METHODS
from .tables import TASK_NAMES

_ALPHA_VARIANT = re.compile(r"^alpha=([0-9]*\.?[0-9]+)$")
MARKERS: tuple[str, ...] = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")
# Policies in the order their lines are drawn (others follow in the data's order).
POLICY_ORDER: tuple[str, ...] = ("acting", "stabilizing", "left", "right", "policy")
REFERENCE_STYLES: dict[str, dict[str, str]] = {
    "expert": {"color": "0.35", "linestyle": "--"},
    "noop": {"color": "0.55", "linestyle": ":"},
}
Y_LIMITS = (-5.0, 105.0)          # success in percent, with room for markers at 0 and 100
DEMO_OFFSET_DECADES = 0.04        # horizontal offset between methods on the log demos axis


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


def _method_label(method: str, labels: Mapping[str, str] | None) -> str:
    """The method's label (``Runner.label``, passed in as ``labels``), else its key."""
    return (labels or {}).get(method, method)


def _reference_label(method: str, labels: Mapping[str, str] | None) -> str:
    return f"{_method_label(method, labels)} (reference, not in the paper)"


def _draw_references(ax: Axes, refs: pd.DataFrame, labels: Mapping[str, str] | None) -> None:
    """Grey horizontal lines at the reference methods' success: ``refs`` holds their rows of
    one panel (their value does not depend on the demos or alpha, so their rows are averaged)."""
    for method in REFERENCE_METHODS:
        g = refs[refs["method"] == method]
        if len(g):
            ax.axhline(float(g["mean"].mean()), linewidth=1.2, label=_reference_label(method, labels),
                       **REFERENCE_STYLES[method])


def _figure_legend(fig: Figure, axes: list[Axes], labels: Mapping[str, str] | None) -> None:
    """One legend below the panels, each label once (a legend inside a panel hides its data)."""
    entries: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    references = {_reference_label(m, labels) for m in REFERENCE_METHODS}
    entries = dict(sorted(entries.items(), key=lambda kv: kv[0] in references))   # references last
    if entries:
        fig.legend(list(entries.values()), list(entries), loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=max(1, min(4, len(entries), 2 * len(axes))), fontsize="small", frameon=False)


def _seed_error(g: pd.DataFrame) -> pd.Series | None:
    """Error bars: the standard deviation over seeds, where a point has more than one seed."""
    several = (g["n_seeds"].astype(float) > 1) & g["std"].notna()   # the paper's means have no spread
    if not several.any():
        return None
    return g["std"].where(several, 0.0).fillna(0.0)


def success_vs_demos_figure(agg: pd.DataFrame, *, table: str = "sim-results",
                            labels: Mapping[str, str] | None = None) -> Figure | None:
    """Success against demos, one panel per task, one line per method (needs 2+ demo counts).

    Each method has its own marker and a small offset along the demos axis (so methods with the
    same value stay visible), error bars over seeds where a point has several; the reference
    methods are horizontal lines.
    """
    data = agg[(agg["table"] == table) & (agg["variant"] == "")]
    if data.empty or data["demos"].nunique() < 2:
        return None
    is_ref = data["method"].isin(REFERENCE_METHODS)
    refs, compared = data[is_ref], data[~is_ref]
    tasks = list(dict.fromkeys(data["task"]))
    methods = list(dict.fromkeys(compared["method"]))
    demos = sorted(int(d) for d in data["demos"].unique())
    fig, axes = _grid(len(tasks))
    for ax, task in zip(axes, tasks, strict=True):
        for i, method in enumerate(methods):
            g = compared[(compared["task"] == task) & (compared["method"] == method)].sort_values("demos")
            if g.empty:
                continue
            shift = 10.0 ** ((i - (len(methods) - 1) / 2.0) * DEMO_OFFSET_DECADES)
            ax.errorbar(g["demos"].astype(float) * shift, g["mean"], yerr=_seed_error(g),
                        marker=MARKERS[i % len(MARKERS)], markersize=6, capsize=3,
                        color=f"C{i % 10}", label=_method_label(str(method), labels))
        _draw_references(ax, refs[refs["task"] == task], labels)
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(demos, [str(d) for d in demos])
        ax.set_xlim(demos[0] / 10 ** 0.25, demos[-1] * 10 ** 0.25)
        ax.set_ylim(*Y_LIMITS)
        ax.set_title(TASK_NAMES.get(task, task))
        ax.set_xlabel("training demonstrations")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
    _figure_legend(fig, axes, labels)
    fig.tight_layout()
    return fig


def plot_success_vs_demos(agg: pd.DataFrame, stem: Path, *, table: str = "sim-results",
                          labels: Mapping[str, str] | None = None) -> list[Path]:
    """:func:`success_vs_demos_figure` written as ``stem``.png and .pdf."""
    fig = success_vs_demos_figure(agg, table=table, labels=labels)
    return _save(fig, stem) if fig is not None else []


def success_vs_alpha_figure(agg: pd.DataFrame, labels: Mapping[str, str] | None = None) -> Figure | None:
    """Success against alpha per (method, task, demos); auto-alpha as a dashed line, the
    reference methods of the same task and demos as grey lines."""
    alpha = agg["variant"].astype(str).str.extract(_ALPHA_VARIANT, expand=False).astype(float)
    fixed = agg.assign(alpha=alpha)[alpha.notna()]
    if fixed.empty:
        return None
    auto = agg[agg["variant"] == "auto_alpha"]
    refs = agg[agg["method"].isin(REFERENCE_METHODS) & (agg["variant"] == "")]
    keys = list(dict.fromkeys(zip(fixed["task"], fixed["demos"], strict=True)))
    methods = list(dict.fromkeys(fixed["method"]))
    fig, axes = _grid(len(keys))
    for ax, (task, demos) in zip(axes, keys, strict=True):
        panel = fixed[(fixed["task"] == task) & (fixed["demos"] == demos)]
        for method, g in panel.groupby("method", sort=False):
            i = methods.index(method)
            color = f"C{i % 10}"
            g = g.groupby("alpha", as_index=False).agg(mean=("mean", "mean"), std=("std", "mean"),
                                                       n_seeds=("n_seeds", "min"))
            ax.errorbar(g["alpha"], g["mean"], yerr=_seed_error(g), marker=MARKERS[i % len(MARKERS)],
                        capsize=3, color=color, label=_method_label(str(method), labels))
            a = auto[(auto["task"] == task) & (auto["demos"] == demos) & (auto["method"] == method)]
            if len(a):
                ax.axhline(float(a["mean"].mean()), linestyle="--", color=color,
                           label=f"{_method_label(str(method), labels)}, auto $\\alpha$")
        _draw_references(ax, refs[(refs["task"] == task) & (refs["demos"] == demos)], labels)
        ax.set_ylim(*Y_LIMITS)
        ax.set_title(f"{TASK_NAMES.get(task, task)}, {demos} demos")
        ax.set_xlabel(r"$\alpha$")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def plot_success_vs_alpha(agg: pd.DataFrame, stem: Path, labels: Mapping[str, str] | None = None) -> list[Path]:
    """:func:`success_vs_alpha_figure` written as ``stem``.png and .pdf."""
    fig = success_vs_alpha_figure(agg, labels)
    return _save(fig, stem) if fig is not None else []


def _policy_rank(policy: str) -> tuple[int, str]:
    return (POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER), policy)


def checkpoint_curves_figure(ckpt: pd.DataFrame) -> Figure | None:
    """Validation success per checkpoint, one panel per cell, one line per policy of the cell
    (acting and stabilizing, left and right, or the one ``policy``).

    ``ckpt`` has the columns ``cell, policy, checkpoint_step, success`` and optionally ``chosen``
    (:func:`reports.data.load_checkpoints`); repeated (cell, policy, step) rows are averaged.
    A star marks the checkpoint the cell's test used, or, in a cell without ``chosen`` ones (its
    test not recorded), each line's best validation checkpoint. Lines of a panel differ in
    marker and line style, so equal curves stay visible.
    """
    missing = [c for c in CHECKPOINT_COLUMNS if c not in ckpt.columns]
    if missing:
        raise ValueError(f"checkpoint frame lacks columns: {', '.join(missing)}")
    if ckpt.empty:
        return None
    frame = ckpt.assign(chosen=ckpt["chosen"].astype(bool) if "chosen" in ckpt.columns else False)
    data = frame.groupby(["cell", "policy", "checkpoint_step"], as_index=False, sort=False).agg(
        success=("success", "mean"), chosen=("chosen", "any"))
    cells = list(dict.fromkeys(data["cell"]))
    fig, axes = _grid(len(cells), width=4.0)
    for ax, cell in zip(axes, cells, strict=True):
        panel = data[data["cell"] == cell]
        any_chosen = bool(panel["chosen"].any())
        star_label = "chosen for the test" if any_chosen else "best validation"
        policies = sorted(dict.fromkeys(panel["policy"].astype(str)), key=_policy_rank)
        stars = []
        for i, policy in enumerate(policies):
            g = panel[panel["policy"] == policy].sort_values("checkpoint_step")
            color = f"C{i % 10}"
            ax.plot(g["checkpoint_step"], g["success"], color=color, label=policy,
                    linestyle=("-", "--", "-.", ":")[i % 4], marker=MARKERS[i % len(MARKERS)],
                    markersize=max(4.0, 9.0 - 2.5 * i), markerfacecolor="none" if i % 2 == 0 else color)
            stars.append((g[g["chosen"]] if any_chosen else g.loc[[g["success"].idxmax()]], color))
        for i, (marked, color) in enumerate(stars):   # after the lines; nested sizes where they meet
            ax.plot(marked["checkpoint_step"], marked["success"], marker="*", markersize=max(7.0, 16.0 - 5.0 * i),
                    color=color, markeredgecolor="black", linestyle="none",
                    label=star_label if i == 0 else "_nolegend_")
        steps = sorted(int(x) for x in panel["checkpoint_step"].unique())
        if len(steps) <= 8:                 # the checkpoints themselves as ticks
            ax.set_xticks(steps, [str(x) for x in steps])
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylim(*Y_LIMITS)
        ax.set_title(str(cell), fontsize="small")
        ax.set_xlabel("checkpoint step")
        ax.set_ylabel("validation success (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    fig.tight_layout()
    return fig


def plot_checkpoint_curves(ckpt: pd.DataFrame, stem: Path) -> list[Path]:
    """:func:`checkpoint_curves_figure` written as ``stem``.png and .pdf."""
    fig = checkpoint_curves_figure(ckpt)
    return _save(fig, stem) if fig is not None else []


def training_curves_figure(logs: pd.DataFrame, labels: Mapping[str, str] | None = None) -> Figure | None:
    """Training loss against step, one panel per (method, task), one line per policy and cell
    (seed, demos) of that panel; the voxel methods' translation error in voxels (dotted, right
    axis) where the logs have it. ``logs``: :func:`reports.runfolder.load_training_logs`."""
    if logs is None or logs.empty:
        return None
    tasks = list(TASK_NAMES)
    groups = sorted(dict.fromkeys(zip(logs["method"], logs["task"])),
                    key=lambda g: (str(g[0]), tasks.index(g[1]) if g[1] in tasks else len(tasks), str(g[1])))
    fig, axes = _grid(len(groups), width=4.2, height=3.2)
    for ax, (method, task) in zip(axes, groups, strict=True):
        panel = logs[(logs["method"] == method) & (logs["task"] == task)]
        err_ax = None
        lines = list(dict.fromkeys(zip(panel["cell"], panel["policy"])))
        for i, (cell, policy) in enumerate(lines):
            g = panel[(panel["cell"] == cell) & (panel["policy"] == policy)].sort_values("step")
            tail = "/".join(str(cell).split("/")[2:])
            name = f"{policy} {tail}".strip() if len(set(panel["cell"])) > 1 else str(policy)
            ax.plot(g["step"], g["loss"], color=f"C{i % 10}", marker=MARKERS[i % len(MARKERS)], markersize=3,
                    label=name)
            err = pd.to_numeric(g["trans_err_voxels"], errors="coerce")
            if err.notna().any():
                err_ax = err_ax or ax.twinx()
                err_ax.plot(g["step"], err, color=f"C{i % 10}", linestyle=":", linewidth=1.0)
        if err_ax is not None:
            err_ax.set_ylabel("translation error (voxels, dotted)", fontsize="x-small")
        if (panel["loss"] > 0).all() and panel["loss"].max() > 20 * panel["loss"].min():
            ax.set_yscale("log")
        ax.set_title(f"{_method_label(str(method), labels)}: {TASK_NAMES.get(task, task)}", fontsize="small")
        ax.set_xlabel("step")
        ax.set_ylabel("total loss")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    fig.tight_layout()
    return fig


def plot_training_curves(logs: pd.DataFrame, stem: Path, labels: Mapping[str, str] | None = None) -> list[Path]:
    """:func:`training_curves_figure` written as ``stem``.png and .pdf."""
    fig = training_curves_figure(logs, labels)
    return _save(fig, stem) if fig is not None else []


def failure_breakdown_figure(failures: pd.DataFrame) -> Figure | None:
    """Test episodes per outcome, one stacked horizontal bar per (cell, task): success first (green),
    then each failure cause in a colour of its own (the same cause the same colour in every bar).
    ``failures``: :func:`reports.runfolder.load_failures`."""
    if failures is None or failures.empty:
        return None
    bars = list(dict.fromkeys(zip(failures["cell"], failures["task"])))
    totals = failures.groupby("cause")["episodes"].sum()
    causes = ["success"] * ("success" in totals.index) + sorted((c for c in totals.index if c != "success"),
                                                                 key=lambda c: (-totals[c], c))
    colours = {"success": "#2ca02c"}
    palette = ["#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
               "#1f77b4", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5"]
    for i, c in enumerate(x for x in causes if x != "success"):
        colours[c] = palette[i % len(palette)]
    fig = Figure(figsize=(9.0, 1.2 + 0.28 * len(bars)))
    ax = fig.add_subplot(1, 1, 1)
    left = [0.0] * len(bars)
    for cause in causes:
        vals = []
        for cell, task in bars:
            sel = failures[(failures["cell"] == cell) & (failures["task"] == task) & (failures["cause"] == cause)]
            vals.append(float(sel["episodes"].sum()))
        if any(vals):
            ax.barh(range(len(bars)), vals, left=left, color=colours[cause], label=cause.replace("_", " "),
                    edgecolor="white", linewidth=0.5)
        left = [a + b for a, b in zip(left, vals)]
    names = [f"{cell} [{task}]" if "+" in "".join(str(cell).split("/")[1:2]) else str(cell) for cell, task in bars]
    ax.set_yticks(range(len(bars)), names, fontsize="x-small")
    ax.invert_yaxis()
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("test episodes")
    ax.set_title("outcome of every test episode, per cell", fontsize="small")
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_failure_breakdown(failures: pd.DataFrame, stem: Path) -> list[Path]:
    """:func:`failure_breakdown_figure` written as ``stem``.png and .pdf."""
    fig = failure_breakdown_figure(failures)
    return _save(fig, stem) if fig is not None else []
