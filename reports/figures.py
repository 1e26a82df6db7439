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

Every method is named with what it stands on (:func:`method_name`: its stand-ins, and why it is an
upper bound, as reports/standins.py reads them off its results), and every figure says what its
error bars are (the standard deviation over training seeds, and which points have none). Given the
paper's cells (``paper_agg``, ``report --compare-paper``), the success figures mark the paper's value
of each method in the method's colour: hollow markers on a dashed line, "paper (n seeds)".

Each ``plot_*`` returns the files it wrote, or an empty list when the data it needs is absent;
each ``*_figure`` builds the same figure without writing it (None without data).
"""
from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path

import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from tasks.atomic import atomic_path

from .data import REFERENCE_METHODS
from .layouts import TASK_NAMES
from .schema import CHECKPOINT_COLUMNS
from .standins import describe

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


#: a stand-in that makes a result an upper bound of the paper's method, said in a legend's few words
UPPER_BOUND_WORDS: dict[tuple[str, str], str] = {("lmp", "scripted"): "perfect-LLM upper bound"}
STAND_INS_NOTE = "in parentheses: the stand-ins for the paper's components, and upper bounds"


def _method_label(method: str, labels: Mapping[str, str] | None) -> str:
    """The method's label (``Runner.label``, passed in as ``labels``), else its key."""
    return (labels or {}).get(method, method)


def stand_in_words(rows: pd.DataFrame | None) -> list[str]:
    """What the cells ``rows`` (of :func:`reports.data.aggregate`) stand on, in a legend's words:
    the stand-in that makes them an upper bound first ("scripted programs: perfect-LLM upper
    bound"), then the others ("simulator mask", "learned word embedding"); an upper bound with no
    such stand-in (the scripted expert) as "upper bound: <why>"."""
    if rows is None or rows.empty or "stand_ins" not in rows.columns:
        return []
    pairs: dict[tuple[str, str], None] = {}
    for text in rows["stand_ins"].dropna():
        pairs.update(dict.fromkeys(tuple(p) for p in json.loads(text or "[]")))
    bounds = list(dict.fromkeys(b for v in rows.get("upper_bound", pd.Series(dtype=object)).dropna()
                                for b in str(v).split("; ") if b))
    first = [f"{describe(*p)}: {UPPER_BOUND_WORDS[p]}" for p in pairs if p in UPPER_BOUND_WORDS and bounds]
    rest = [describe(*p) for p in pairs if not (p in UPPER_BOUND_WORDS and bounds)]
    if bounds and not first:
        first = [f"upper bound: {b}" for b in bounds]
    return first + rest


def method_name(method: str, labels: Mapping[str, str] | None, rows: pd.DataFrame | None = None,
                extra: tuple[str, ...] = ()) -> str:
    """The method's label with what its cells ``rows`` stand on (:func:`stand_in_words`) and
    ``extra`` words in parentheses, one parenthesis: "VoxPoser (scripted programs: perfect-LLM
    upper bound; simulator mask)", "VoxAct-B (ours; simulator mask; learned word embedding)"."""
    label = _method_label(method, labels)
    words = [*extra, *stand_in_words(rows)]
    if not words:
        return label
    if label.endswith(")") and "(" in label:          # "VoxAct-B (ours)": into its parenthesis
        return f"{label[:-1]}; {'; '.join(words)})"
    return f"{label} ({'; '.join(words)})"


def is_upper_bound(rows: pd.DataFrame | None) -> bool:
    return rows is not None and "upper_bound" in rows.columns and bool(
        rows["upper_bound"].fillna("").astype(str).str.len().gt(0).any())


def _reference_label(method: str, labels: Mapping[str, str] | None, rows: pd.DataFrame | None = None) -> str:
    return method_name(method, labels, rows, extra=("reference, not in the paper",))


def _seed_counts(n: pd.Series) -> str:
    got = sorted({int(x) for x in n})
    return str(got[0]) if len(got) == 1 else f"{got[0]}\u2013{got[-1]}"


def _bars_note(points: pd.DataFrame) -> str:
    """What the error bars of ``points`` (the cells a figure draws) are, and which have none."""
    if points.empty:
        return ""
    n = points["n_seeds"].astype(float)
    barred = (n > 1) & points["std"].notna()
    trains = points["trains"].astype(bool) if "trains" in points.columns else pd.Series(True, index=points.index)
    single = ~barred & trains
    untrained = ~barred & ~trains
    if not barred.any():
        return "no error bars: every point is one training seed" + (
            " or a method that trains nothing (one evaluation)" if untrained.any() else "")
    note = f"bars: std over {_seed_counts(n[barred])} training seeds"
    gaps = []
    if single.any():
        gaps.append("a point of 1 seed")
    if untrained.any():
        gaps.append("a method that trains nothing (one evaluation)")
    return note + (f"; no bar on {' or '.join(gaps)}" if gaps else "")


def _paper_handle(n_seeds: pd.Series) -> Line2D:
    """The legend entry of the paper's values: a hollow marker on a dashed line."""
    return Line2D([], [], color="0.3", marker="o", markerfacecolor="none", linestyle="--", linewidth=1.0,
                  label=f"paper ({_seed_counts(n_seeds)} seeds), in each method's colour")


PAPER_STYLE = {"linestyle": "--", "linewidth": 1.0, "markerfacecolor": "none", "markersize": 7,
               "markeredgewidth": 1.3, "alpha": 0.85}


def _top_note(fig: Figure, text: str) -> None:
    """``text`` above the panels (after tight_layout; the saved image's tight box takes it in)."""
    fig.text(0.5, 1.0, text, ha="center", va="bottom", fontsize="small")


def _draw_references(ax: Axes, refs: pd.DataFrame, labels: Mapping[str, str] | None,
                     named: pd.DataFrame | None = None) -> None:
    """Grey horizontal lines at the reference methods' success: ``refs`` holds their rows of
    one panel (their value does not depend on the demos or alpha, so their rows are averaged);
    ``named``, their rows of the whole figure, names them (one legend entry each)."""
    for method in REFERENCE_METHODS:
        g = refs[refs["method"] == method]
        if len(g):
            every = named[named["method"] == method] if named is not None else g
            ax.axhline(float(g["mean"].mean()), linewidth=1.2, label=_reference_label(method, labels, every),
                       **REFERENCE_STYLES[method])


def _figure_legend(fig: Figure, axes: list[Axes], notes: list[str], extra: list[Line2D] = ()) -> None:
    """One legend below the panels, each label once (a legend inside a panel hides its data),
    the references last, titled by ``notes`` (what the bars are, what the parentheses say)."""
    entries: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    for handle in extra:
        entries.setdefault(handle.get_label(), handle)
    entries = dict(sorted(entries.items(), key=lambda kv: "reference, not in the paper" in kv[0]))
    if entries:
        fig.legend(list(entries.values()), list(entries), loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=max(1, min(2, len(entries), len(axes))), fontsize="small", frameon=False,
                   title="\n".join(n for n in notes if n) or None, title_fontsize="small")


def _seed_error(g: pd.DataFrame) -> pd.Series | None:
    """Error bars: the standard deviation over seeds, where a point has more than one seed."""
    several = (g["n_seeds"].astype(float) > 1) & g["std"].notna()   # the paper's means have no spread
    if not several.any():
        return None
    return g["std"].where(several, 0.0).fillna(0.0)


def success_vs_demos_figure(agg: pd.DataFrame, *, table: str = "sim-results",
                            labels: Mapping[str, str] | None = None,
                            paper_agg: pd.DataFrame | None = None) -> Figure | None:
    """Success against demos, one panel per task, one line per method (needs 2+ demo counts).

    Each method has its own marker and a small offset along the demos axis (so methods with the
    same value stay visible), error bars over seeds where a point has several; an upper bound
    (VoxPoser's scripted programs) a dotted line; the reference methods are horizontal lines.
    ``paper_agg`` (the paper's cells) adds each method's published values in its colour.
    """
    data = agg[(agg["table"] == table) & (agg["variant"] == "")]
    if data.empty or data["demos"].nunique() < 2:
        return None
    is_ref = data["method"].isin(REFERENCE_METHODS)
    refs, compared = data[is_ref], data[~is_ref]
    tasks = list(dict.fromkeys(data["task"]))
    methods = list(dict.fromkeys(compared["method"]))
    paper = (paper_agg[(paper_agg["table"] == table) & (paper_agg["variant"] == "")
                       & paper_agg["method"].isin(methods) & paper_agg["task"].isin(tasks)]
             if paper_agg is not None else compared.iloc[:0])
    demos = sorted({int(d) for d in data["demos"].unique()} | {int(d) for d in paper["demos"].unique()})
    fig, axes = _grid(len(tasks))
    for ax, task in zip(axes, tasks, strict=True):
        for i, method in enumerate(methods):
            g = compared[(compared["task"] == task) & (compared["method"] == method)].sort_values("demos")
            if g.empty:
                continue
            every = compared[compared["method"] == method]
            shift = 10.0 ** ((i - (len(methods) - 1) / 2.0) * DEMO_OFFSET_DECADES)
            ax.errorbar(g["demos"].astype(float) * shift, g["mean"], yerr=_seed_error(g),
                        marker=MARKERS[i % len(MARKERS)], markersize=6, capsize=3, color=f"C{i % 10}",
                        linestyle=":" if is_upper_bound(every) else "-",
                        label=method_name(str(method), labels, every))
            p = paper[(paper["task"] == task) & (paper["method"] == method)].sort_values("demos")
            if len(p):
                ax.plot(p["demos"].astype(float) * shift, p["mean"], marker=MARKERS[i % len(MARKERS)],
                        color=f"C{i % 10}", label="_nolegend_", **PAPER_STYLE)
        _draw_references(ax, refs[refs["task"] == task], labels, refs)
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(demos, [str(d) for d in demos])
        ax.set_xlim(demos[0] / 10 ** 0.25, demos[-1] * 10 ** 0.25)
        ax.set_ylim(*Y_LIMITS)
        ax.set_title(TASK_NAMES.get(task, task))
        ax.set_xlabel("training demonstrations")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
    _figure_legend(fig, axes, [_bars_note(compared), STAND_INS_NOTE],
                   [_paper_handle(paper["n_seeds"])] if len(paper) else [])
    fig.tight_layout()
    return fig


def plot_success_vs_demos(agg: pd.DataFrame, stem: Path, *, table: str = "sim-results",
                          labels: Mapping[str, str] | None = None,
                          paper_agg: pd.DataFrame | None = None) -> list[Path]:
    """:func:`success_vs_demos_figure` written as ``stem``.png and .pdf."""
    fig = success_vs_demos_figure(agg, table=table, labels=labels, paper_agg=paper_agg)
    return _save(fig, stem) if fig is not None else []


def success_vs_alpha_figure(agg: pd.DataFrame, labels: Mapping[str, str] | None = None,
                            paper_agg: pd.DataFrame | None = None,
                            predefined_alpha: Mapping[str, float] | None = None) -> Figure | None:
    """Success against alpha per (method, task, demos); auto-alpha as a dashed line, the
    reference methods of the same task and demos as grey lines. ``paper_agg`` adds the paper's
    VLM-estimated alpha (a dotted line) and its predefined alpha (a hollow marker at the task's
    ``predefined_alpha``), in the method's colour."""
    alpha = agg["variant"].astype(str).str.extract(_ALPHA_VARIANT, expand=False).astype(float)
    fixed = agg.assign(alpha=alpha)[alpha.notna()]
    if fixed.empty:
        return None
    auto = agg[agg["variant"] == "auto_alpha"]
    refs = agg[agg["method"].isin(REFERENCE_METHODS) & (agg["variant"] == "")]
    keys = list(dict.fromkeys(zip(fixed["task"], fixed["demos"], strict=True)))
    methods = list(dict.fromkeys(fixed["method"]))
    paper = (paper_agg[(paper_agg["table"] == "auto-alpha") & paper_agg["method"].isin(methods)]
             if paper_agg is not None else fixed.iloc[:0])
    drawn_paper = []
    fig, axes = _grid(len(keys))
    for ax, (task, demos) in zip(axes, keys, strict=True):
        panel = fixed[(fixed["task"] == task) & (fixed["demos"] == demos)]
        for method, g in panel.groupby("method", sort=False):
            i = methods.index(method)
            color = f"C{i % 10}"
            name = method_name(str(method), labels, agg[agg["method"] == method])
            g = g.groupby("alpha", as_index=False).agg(mean=("mean", "mean"), std=("std", "mean"),
                                                       n_seeds=("n_seeds", "min"))
            ax.errorbar(g["alpha"], g["mean"], yerr=_seed_error(g), marker=MARKERS[i % len(MARKERS)],
                        capsize=3, color=color, label=name)
            a = auto[(auto["task"] == task) & (auto["demos"] == demos) & (auto["method"] == method)]
            if len(a):
                ax.axhline(float(a["mean"].mean()), linestyle="--", color=color, label=f"{name}, auto $\\alpha$")
            p = paper[(paper["task"] == task) & (paper["demos"] == demos) & (paper["method"] == method)]
            for variant, row in ((v, p[p["variant"] == v]) for v in ("auto_alpha", "")):
                if row.empty:
                    continue
                n = _seed_counts(row["n_seeds"])
                if variant == "auto_alpha":
                    ax.axhline(float(row["mean"].iloc[0]), linestyle=":", linewidth=1.3, color=color,
                               label=f"paper ({n} seeds), auto $\\alpha$")
                elif predefined_alpha and task in predefined_alpha:
                    ax.plot([float(predefined_alpha[task])], [float(row["mean"].iloc[0])], color=color,
                            marker=MARKERS[i % len(MARKERS)], label=f"paper ({n} seeds), predefined $\\alpha$",
                            **{**PAPER_STYLE, "linestyle": "none"})
                drawn_paper.append(row)
        _draw_references(ax, refs[(refs["task"] == task) & (refs["demos"] == demos)], labels, refs)
        ax.set_ylim(*Y_LIMITS)
        ax.set_title(f"{TASK_NAMES.get(task, task)}, {demos} demos")
        ax.set_xlabel(r"$\alpha$")
        ax.set_ylabel("test success (%)")
        ax.grid(alpha=0.3)
    _figure_legend(fig, axes, [_bars_note(pd.concat([fixed, auto[auto["method"].isin(methods)]])), STAND_INS_NOTE])
    fig.tight_layout()
    return fig


def plot_success_vs_alpha(agg: pd.DataFrame, stem: Path, labels: Mapping[str, str] | None = None,
                          paper_agg: pd.DataFrame | None = None,
                          predefined_alpha: Mapping[str, float] | None = None) -> list[Path]:
    """:func:`success_vs_alpha_figure` written as ``stem``.png and .pdf."""
    fig = success_vs_alpha_figure(agg, labels, paper_agg, predefined_alpha)
    return _save(fig, stem) if fig is not None else []


def _policy_rank(policy: str) -> tuple[int, str]:
    return (POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER), policy)


def checkpoint_curves_figure(ckpt: pd.DataFrame) -> Figure | None:
    """Validation success per checkpoint, one panel per cell, one line per policy of the cell
    (acting and stabilizing, left and right, or the one ``policy``).

    ``ckpt`` has the columns ``cell, policy, checkpoint_step, success`` and optionally ``chosen``
    (:func:`reports.results.load_checkpoints`); repeated (cell, policy, step) rows are averaged.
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
    _top_note(fig, "each line: one training run's checkpoints (one seed) on the validation episodes; no error bars")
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
    _top_note(fig, "each line: one training run (one seed, one policy); no error bars")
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
    ax.set_title("outcome of every test episode, per cell (episode counts of one seed each; no error bars)",
                 fontsize="small")
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_failure_breakdown(failures: pd.DataFrame, stem: Path) -> list[Path]:
    """:func:`failure_breakdown_figure` written as ``stem``.png and .pdf."""
    fig = failure_breakdown_figure(failures)
    return _save(fig, stem) if fig is not None else []
