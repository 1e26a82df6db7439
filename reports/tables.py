"""The numeric tables' LaTeX: a layout of :mod:`reports.layouts` filled from aggregated cells.

:func:`render_table` fills a :class:`reports.layouts.TableSpec` from an aggregated frame
(:func:`reports.data.aggregate`), whether it holds the paper's numbers or a run's, so both go
through the same code: the best value per column in bold, the VoxAct-B row shaded, a cell's marks
and, optionally, its spread and the paper's value beside it. Its caption states what the cells
stand on (:mod:`reports.captions`: seeds, episodes, profiles, stand-ins, upper bounds). The
hyperparameter table is :mod:`reports.hparam_table`'s; the LaTeX both share :mod:`reports.latex`'s.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import pandas as pd

from .captions import CaptionFacts, caption_facts
from .latex import OURS_COLOR, RenderedTable, escape_latex, wrap_table
from .layouts import TableSpec, cells_by_key

Spread = Literal["none", "std", "ci"]

SIM_MARK = r"\diamond"
SELECTION_COST_HEADER = "Val.\\ evaluations"
PROVENANCE_MARK = r"\S"
PROVENANCE_NOTE = "not traceable to one clean commit's code:"
OTHER_METHODS_NOTE = ("Rows marked ``not in the paper'' are methods added to this harness, on the same "
                      "test episodes; never bold, not compared with the paper.")
REFERENCE_NOTE = ("Rows in italics are references, not in the paper: the scripted expert that records "
                  "the demonstrations (an upper bound) and a policy whose arms hold still (a lower "
                  "bound), on the same test episodes; never bold, not compared with the paper.")


@dataclass(frozen=True)
class RenderOptions:
    spread: Spread = "none"
    compare_paper: bool = False


def _fmt(value: float) -> str:
    return f"{value:.1f}"


def _signed(value: float) -> str:
    return f"${value:+.1f}$"


def _spread_text(rec: pd.Series, spread: Spread) -> str:
    if spread == "std" and math.isfinite(rec["std"]):
        return rf" $\pm$ {_fmt(rec['std'])}"
    if spread == "ci" and math.isfinite(rec["ci_lo"]) and math.isfinite(rec["ci_hi"]):
        return rf" $\pm$ {_fmt((rec['ci_hi'] - rec['ci_lo']) / 2.0)}"
    return ""


def _marks(rec: pd.Series, mark_sim: bool = True) -> list[str]:
    """The cell's marks other than its stand-ins' (those are :class:`reports.captions.CaptionFacts`')."""
    marks = []
    if bool(rec.get("mixed_provenance", False)):
        marks.append(PROVENANCE_MARK)
    if mark_sim and str(rec.get("sim", "") or "") not in ("", "pybullet"):
        marks.append(SIM_MARK)
    return marks


def _trains(rec: pd.Series) -> bool:
    return bool(rec.get("trains", True))      # aggregate() sets it on every row; True where unknown


def _script(marks: Sequence[str], note: str) -> str:
    """Marks as a superscript and a cell's own count (``CaptionFacts.cell_note``) as a subscript,
    in one math group; "" for neither."""
    if not marks and not note:
        return ""
    sup = "^{" + ",".join(marks) + "}" if marks else ""
    sub = "_{\\mathrm{" + note.replace(" ", "\\ ") + "}}" if note else ""
    return f"${sup}{sub}$"


def _cell_text(rec: pd.Series | None, paper: pd.Series | None, *, bold: bool,
               options: RenderOptions, mark_sim: bool = True, facts: CaptionFacts | None = None,
               row_marks: Sequence[str] = ()) -> tuple[str, list[str]]:
    """A cell's LaTeX and its marks; ``row_marks``: the stand-in marks its row's label carries."""
    marks: list[str] = []
    if rec is None:
        text = "-"
    else:
        number = _fmt(rec["mean"])
        text = (rf"\textbf{{{number}}}" if bold else number) + _spread_text(rec, options.spread)
        own = [m for m in facts.cell_marks(rec) if m not in row_marks] if facts else []
        marks = own + _marks(rec, mark_sim)
        text += _script(marks, facts.cell_note(rec) if facts else "")
    if options.compare_paper:   # the paper's value on a second line: the table keeps its width
        if paper is None:
            below = r"{\scriptsize(-)}"
        elif rec is None:
            below = rf"{{\scriptsize({_fmt(paper['mean'])})}}"
        else:
            diff = round(rec["mean"], 1) - round(paper["mean"], 1)
            below = rf"{{\scriptsize({_fmt(paper['mean'])}, {_signed(diff)})}}"
        text = rf"\begin{{tabular}}[t]{{@{{}}c@{{}}}}{text}\\{below}\end{{tabular}}"   # the number level with its row
    return text, marks


def _header_lines(spec: TableSpec) -> list[str]:
    n_lines = max(len(g.header) for g in spec.groups)
    has_sub = any(c.label for c in spec.columns)
    lines: list[str] = []
    for i in range(n_lines):
        stub = spec.stub_header if (i == n_lines - 1 and not has_sub) else ""
        cells = [stub]
        for g in spec.groups:
            text = g.header[i] if i < len(g.header) else ""
            cells.append(rf"\multicolumn{{{len(g.columns)}}}{{c}}{{{text}}}")
        if spec.selection_cost:
            cells.append(SELECTION_COST_HEADER if i == n_lines - 1 and not has_sub else "")
        lines.append(" & ".join(cells) + r" \\")
    if has_sub:
        rules, start = [], 2
        for g in spec.groups:
            end = start + len(g.columns) - 1
            rules.append(rf"\cmidrule(lr){{{start}-{end}}}")
            start = end + 1
        lines.append(" ".join(rules))
        lines.append(" & ".join([spec.stub_header, *(c.label for c in spec.columns)]
                                + ([SELECTION_COST_HEADER] if spec.selection_cost else [])) + r" \\")
    return lines


def render_table(spec: TableSpec, agg: pd.DataFrame, *, paper_agg: pd.DataFrame | None = None,
                 options: RenderOptions = RenderOptions(), published: bool = False,
                 labels: Mapping[str, str] | None = None,
                 paper_configs: Mapping[str, Mapping[str, Any]] | None = None) -> RenderedTable:
    """The LaTeX fragment (a ``table`` environment) of ``spec`` filled from ``agg``.

    ``agg`` is :func:`reports.data.aggregate`'s frame; ``paper_agg`` the same for the paper,
    needed for ``options.compare_paper``. ``published`` says the numbers are the paper's.
    ``labels`` (method -> label) names the rows that give no label of their own;
    ``paper_configs`` (runner -> paper profile configuration) sets the paper profile's training
    steps beside each row's profile in the caption (:func:`reports.captions.caption_facts`).

    The caption states the seeds and test episodes the cells have, each row's profile, the
    stand-ins (a letter each, on the row's label where all its cells share it, else on the cell)
    and the upper bounds: rows with a cell that :func:`reports.standins.upper_bound` names (the
    scripted-program VoxPoser) stay in their place in italics, marked "(upper bound)", never
    bold and never the best of a column.
    """
    labels = labels or {}
    cells = cells_by_key(agg)
    paper_cells = cells_by_key(paper_agg)
    if options.compare_paper and paper_agg is None:
        raise ValueError("compare_paper needs the paper's numbers (paper_agg)")
    columns = spec.columns
    if options.compare_paper and not any(k in paper_cells for k in spec.cell_keys()):
        options = replace(options, compare_paper=False)     # a table of our own: no paper value to set beside

    # the reference rows (the bounds) that have data, below the paper's rows after a rule
    references = [r for r in spec.reference_rows if any(spec.cell_key(r, col) in cells for col in columns)]
    rows = (*spec.rows, *references)
    shown = [cells[k] for r in rows for c in columns if (k := spec.cell_key(r, c)) in cells]
    facts = caption_facts(pd.DataFrame(shown) if shown else pd.DataFrame(columns=list(agg.columns)),
                          labels=labels, paper_configs=paper_configs, published=published,
                          methods=[r.method for r in rows])

    best: dict[int, float] = {}
    if spec.bold_best:
        for j, col in enumerate(columns):
            vals = [round(float(cells[k]["mean"]), 1) for r in spec.rows
                    if (k := spec.cell_key(r, col)) in cells and not facts.is_upper_bound(cells[k])]
            if vals:
                best[j] = max(vals)

    body: list[str] = []
    used_marks: set[str] = set()
    provenance: set[str] = set()
    filled = 0
    untrained: set[str] = set()      # the rows of methods that train nothing (evaluated once)
    for i, row in enumerate(rows):
        reference = i >= len(spec.rows)
        recs = [cells.get(spec.cell_key(row, col)) for col in columns]
        have = [r for r in recs if r is not None]
        # the stand-ins every cell of the row shares go on its label, the others on their cells
        row_marks = [m for m in (facts.cell_marks(have[0]) if have else ())
                     if all(m in facts.cell_marks(r) for r in have)]
        bound = any(facts.is_upper_bound(r) for r in have)
        texts = []
        costs: list[float] = []
        for j, (col, rec) in enumerate(zip(columns, recs, strict=True)):
            key = spec.cell_key(row, col)
            bold = (not reference and rec is not None and j in best and not facts.is_upper_bound(rec)
                    and round(float(rec["mean"]), 1) == best[j])
            # a reference row is not in the paper: nothing to compare it with
            text, marks = _cell_text(rec, None if reference else paper_cells.get(key), bold=bold,
                                     options=replace(options, compare_paper=False) if reference else options,
                                     mark_sim=spec.mark_sim, facts=facts, row_marks=row_marks)
            texts.append(text)
            used_marks.update(marks)
            if PROVENANCE_MARK in marks:       # what is not one clean commit's code, for the footnote
                provenance.add(str(rec.get("provenance_note") or ""))
            if rec is not None and not math.isnan(float(rec.get("selection_evaluations", math.nan))):
                costs.append(float(rec["selection_evaluations"]))
            if rec is not None:
                filled += 1
                if not reference and not _trains(rec):
                    untrained.add(row.text(labels))
        if spec.selection_cost:     # the row's cells' mean (over their seeds and columns)
            texts.append(f"{sum(costs) / len(costs):.0f}" if costs else "-")
        label_marks = _script(row_marks, "")
        if reference:
            if i == len(spec.rows):
                body.append(r"\midrule")
            body.append(" & ".join([rf"\textit{{{row.text(labels)} ({row.note})}}" + label_marks, *texts]) + r" \\")
        elif bound:
            body.append(" & ".join([rf"\textit{{{row.text(labels)}}}" + label_marks + r" \textit{(upper bound)}",
                                    *texts]) + r" \\")
        else:
            prefix = rf"\rowcolor{{{OURS_COLOR}}} " if (row.ours and spec.shade_ours) else ""
            body.append(prefix + " & ".join([row.text(labels) + label_marks, *texts]) + r" \\")
    n_rows = len(rows)

    tabular = [
        r"\begin{tabular}{l" + "c" * (len(columns) + spec.selection_cost) + "}",
        r"\toprule",
        *_header_lines(spec),
        r"\midrule",
        *body,
        r"\bottomrule",
        r"\end{tabular}",
    ]
    notes = []
    if PROVENANCE_MARK in used_marks:
        notes.append(f"$^{{{PROVENANCE_MARK}}}$ {PROVENANCE_NOTE} {escape_latex('; '.join(sorted(provenance)))}.")
    if SIM_MARK in used_marks:
        sims = sorted({str(r["sim"]) for r in cells.values() if str(r.get("sim", "") or "") not in ("", "pybullet")})
        notes.append(f"$^{{{SIM_MARK}}}$ ran on {escape_latex(', '.join(sims))}; the other cells on PyBullet.")
    if untrained:
        names = sorted(untrained)
        notes.append(f"{', '.join(names)} train{'s' if len(names) == 1 else ''} nothing: one evaluation on the "
                     "test episodes, not a mean over training seeds" +
                     (", shown in every demo column." if len({c.demos for c in columns}) > 1 else "."))
    if any(r.note == "reference" for r in references):
        notes.append(REFERENCE_NOTE)
    if any(r.note != "reference" for r in references):
        notes.append(OTHER_METHODS_NOTE)

    demos = sorted({c.demos for c in columns})
    caption = spec.caption.replace("{demos}", " or ".join(str(d) for d in demos))
    caption += " " + _caption_tail(spec, facts, options, published, filled < n_rows * len(columns))
    return RenderedTable(spec.id, wrap_table(spec.id, tabular, notes, caption), filled,
                         n_rows * len(columns))


def caption_latex(facts: CaptionFacts) -> list[str]:
    """The caption's sentences of :class:`reports.captions.CaptionFacts` in LaTeX: the seeds and
    episodes, the profiles, the stand-ins' legend (their marks as superscripts), the upper bounds."""
    out = [escape_latex(facts.seeds_sentence(" as a subscript"))]
    if facts.profiles:
        out.append(escape_latex(facts.profile_sentence()))
    if facts.stand_ins:
        out.append("Stand-ins: " + "; ".join(f"$^{{{n.mark}}}$\\,{escape_latex(n.long)}" for n in facts.stand_ins)
                   + ".")
    if facts.upper_bounds:
        out.append(escape_latex(facts.upper_bound_sentence().replace(" (never bold", " (in italics, never bold")))
    if facts.choices:
        out.append(escape_latex(facts.choice_sentence()))
    return out


def _caption_tail(spec: TableSpec, facts: CaptionFacts, options: RenderOptions, published: bool,
                  any_dash: bool) -> str:
    seeds, *rest = caption_latex(facts)
    if options.spread == "std":
        seeds = seeds[:-1] + r"; $\pm$ standard deviation over seeds."
    elif options.spread == "ci":
        seeds = seeds[:-1] + r"; $\pm$ half-width of the bootstrap 95\% confidence interval over seeds."
    parts = [seeds]
    if published:
        parts.append("Numbers as published" + ("." if spec.in_paper else
                                               " in the paper's appendix text (no table there)."))
    else:
        parts.append("Numbers reproduced by this benchmark.")
    parts += rest
    if options.compare_paper:
        parts.append("In parentheses, below a number: the paper's value and the difference (reproduced $-$ paper).")
    if any_dash:
        parts.append("A dash (``-'') marks a cell not run.")
    return " ".join(parts)
