"""Where a run's ordering of methods agrees with the paper's, and where it does not.

The paper's conclusions are orderings, not numbers: VoxAct-B above every baseline on each task,
each ablation below VoxAct-B (w/o VLMs far below), 100 demos above 10, VoxAct-B above ACT when
both train on all tasks at once; and in the appendix, three cameras above the front one alone,
the predefined alpha above the VLM-estimated one, VoxAct-B above ACT on new appearances, and
ACT's and Diffusion Policy's FAS+NSV above FAS. Each claim is read off the paper's table and off the run's
aggregate the same way; the verdict compares the two:

``agrees``        the run orders the methods as the paper does;
``disagrees``     it does not: the row names the evidence, from the run's records, of the cells
                  involved: their test episodes' outcomes (failure causes) and waypoint misses
                  (per role and expert waypoint, the median distance in cm from the waypoint to
                  the nearest grasp point that role's arm reached; ``tasks.env``);
``not measured``  the run lacks a cell the claim needs;
``uninformative``  the run's cells cannot show a difference: the gaps the call rests on are
                  between cells that no test layout separates (both at 0%, both at 100%, or the
                  same outcome on every layout); not a disagreement.

A comparison is "above" when the first mean is strictly higher; with a spread over seeds the
row shows each mean with its seed count, so a reader can see how close a call is. A cell that is
an upper bound of the paper's method (``reports.standins.upper_bound``: the scripted expert, or
VoxPoser with scripted programs in place of the language model, a perfect LLM) is never one of a
claim's baselines: the page sets it apart, in lines of its own that compare the claim's first
cell with that upper bound (a reference, not a verdict on the paper).

Each measured verdict also says whether it stands beyond the noise of how the data were drawn
(reports/stats.py): every gap between two of the run's cells gets a 95% interval and a p-value
from a paired cluster bootstrap over the cells' per-episode outcomes (the test records): test
layouts (episode seeds) resampled once for both cells, training seeds resampled as clusters
within each cell. A claim's p-value is that of its call: "above every one" holds when every gap
does (the largest p of its gaps, an intersection-union test); a reversal when one of the others
is above (the smallest p of those, times the claim's number of gaps, Bonferroni). The page's
claims are one family: their p-values are adjusted with Holm's method, and a verdict stands
"beyond noise" when its adjusted p is below 5%, "within noise" otherwise; no noise is named
where a cell lacks its per-episode records.
"""
from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import pandas as pd

from .data import fill_training_free
from .latex import escape_latex
from .records import RunRecords
from .results import run_folders
from .standins import upper_bound
from .stats import BOOT_SEED, LEVEL, N_BOOT, CellOutcomes, Gap, cell_outcomes, holm, paired_gap


CLAIMS_ID = "ordering"
BASELINES = ("diffusion_policy", "act", "voxposer", "bimanual_peracts")
ABLATIONS = ("voxact_b_wo_vlm", "voxact_b_wo_sam", "voxact_b_wo_acting_stabilizing", "voxact_b_wo_arm_id")
OURS = "voxact_b"
ALPHA = 1.0 - LEVEL      # a claim stands beyond noise when its Holm-adjusted p is below this

Key = tuple[str, str, str, int, str]        # table, method, task, demos, variant

# the appendix's orderings of one method's variants: (table, the better variant, the worse, in words)
APPENDIX_PAIRS = (
    ("single-camera", "", "single_camera", "front and wrist cameras above the front camera alone"),
    ("auto-alpha", "", "auto_alpha", "the predefined alpha above the VLM-estimated one"),
    ("ablation_act_diffusion", "fas_nsv", "fas", "FAS+NSV above FAS"),
)
VARIANT_NAMES = {("single-camera", ""): "3 cameras", ("single-camera", "single_camera"): "front only",
                 ("auto-alpha", ""): "predefined alpha", ("auto-alpha", "auto_alpha"): "estimated alpha",
                 ("ablation_act_diffusion", "fas"): "FAS", ("ablation_act_diffusion", "fas_nsv"): "FAS+NSV"}


@dataclass(frozen=True)
class Claim:
    claim: str          # what the paper says, in words (an upper-bound line: the comparison)
    paper: str          # the paper's numbers behind it
    ours: str           # the run's numbers
    verdict: str        # "agrees" | "disagrees" | "uninformative" | "not measured"; an upper-bound line: its reading
    evidence: str = ""  # for a disagreement: the outcomes and waypoint misses of the cells involved
    noise: str = ""     # a measured verdict: "beyond" or "within" the noise; "" where not assessed
    gaps: tuple[str, ...] = ()    # the run's gaps (points) with their 95% intervals, one per other cell
    p: float | None = None        # the claim's bootstrap p-value (module doc); None: not assessed
    p_holm: float | None = None   # ``p`` adjusted over the page's family (Holm)
    kind: str = "claim"           # "claim", or "upper_bound": a line comparing a cell with an upper bound

    @property
    def shown_verdict(self) -> str:
        return f"{self.verdict} ({self.noise} noise)" if self.noise else self.verdict


def _index(agg: pd.DataFrame | None) -> dict[Key, pd.Series]:
    if agg is None or agg.empty:
        return {}
    return {(r["table"], r["method"], r["task"], int(r["demos"]), r["variant"]): r for _, r in agg.iterrows()}


def _v(rec: pd.Series) -> str:
    n = int(rec["n_seeds"])
    stand_in = bool(rec.get("stand_in", False)) and str(rec.get("detector", "") or "")
    return (f"{float(rec['mean']):.1f}" + (f" ({n} seeds)" if n > 1 else "")
            + (f" [{rec['detector']} stand-in]" if stand_in else ""))


@dataclass
class Evidence:
    """A cell's test episodes, summed over its seeds: their outcomes, and per role the seeds'
    median waypoint misses (results.parquet's ``waypoint_miss``: per role a list, one per expert
    waypoint, metres; absent in old records); per training seed and test layout (the episode's
    seed) the successes, from the test records; and why the cell is an upper bound, if it is."""
    outcomes: Counter = field(default_factory=Counter)
    waypoint_miss: dict[str, list[list[float]]] = field(default_factory=dict)
    per_layout: dict[int, dict[int, list[float]]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)     # test records that could not be read
    upper_bound: str | None = None

    def table(self) -> CellOutcomes | str:
        """The cell's outcome table (reports/stats.py), or why there is none."""
        if self.missing:
            return f"no per-episode record ({', '.join(self.missing)})"
        if not self.per_layout:
            return "no per-episode records"
        try:
            return cell_outcomes(self.per_layout)
        except ValueError as exc:
            return str(exc)


def cell_evidence(run_dir: Path | str | Sequence[Path | str]) -> dict[Key, Evidence]:
    """Per cell, the evidence of its test episodes (results.parquet's ``failures`` and
    ``waypoint_miss``, and the episodes of the test records its ``record`` column names, read
    through the run's records), summed over the run folders when several are given."""
    out: dict[Key, Evidence] = {}
    for run in run_folders(run_dir):
        _add_evidence(out, run)
    return out


def _add_evidence(out: dict[Key, Evidence], run: Path) -> None:
    path = run / "results" / "results.parquet"
    if not path.is_file():
        return
    df = pd.read_parquet(path)
    if "split" in df.columns:
        df = df[df["split"] == "test"]
    df = df.assign(variant=df["variant"].fillna("").astype(str))
    if "trains" in df.columns:         # a training-free method's one run fills every demo column
        df = fill_training_free(df, set(df.loc[~df["trains"].fillna(True).astype(bool), "method"].astype(str)))
    store = RunRecords(run)
    for _, r in df.iterrows():
        key = (str(r["table"]), str(r["method"]), str(r["task"]), int(r["demos"]), str(r["variant"]))
        ev = out.setdefault(key, Evidence())
        if isinstance(r.get("failures"), str) and r["failures"]:
            ev.outcomes.update(json.loads(r["failures"]))
            add_misses(ev.waypoint_miss, r.get("waypoint_miss"))
        runner = r.get("runner")
        ev.upper_bound = ev.upper_bound or upper_bound(str(runner) if isinstance(runner, str) and runner
                                                       else key[1], r.get("tags"))
        rid = r.get("record")
        if isinstance(rid, str) and rid:
            rec = store.get(rid)
            episodes = (rec or {}).get("episodes")
            if not isinstance(episodes, list) or not all(isinstance(e, Mapping) and "seed" in e for e in episodes):
                ev.missing.append(rid)
                continue
            layouts = ev.per_layout.setdefault(int(r["seed"]), {})
            for e in episodes:
                layouts.setdefault(int(e["seed"]), []).append(1.0 if e.get("success") else 0.0)


def add_misses(per: dict[str, list[list[float]]], value) -> None:
    """Appends one results row's ``waypoint_miss`` (JSON: role -> a miss per waypoint, metres) to
    ``per``'s lists, one list per seed; rows without it (older records) add nothing."""
    if isinstance(value, str) and value:
        for role, m in json.loads(value).items():
            per.setdefault(role, []).append([float(x) for x in m])


def _outcomes(key: Key, evidence: Mapping[Key, Evidence], name) -> str:
    got = evidence.get(key)
    if got is None or not got.outcomes:
        return ""
    n = sum(got.outcomes.values())
    causes = ", ".join(f"{c} {k}" for k, c in sorted(got.outcomes.items(), key=lambda t: (-t[1], t[0]))
                       if k != "success")
    text = f"{name(key)}: {got.outcomes.get('success', 0)}/{n} success" + (f" ({causes})" if causes else "")
    if got.waypoint_miss:
        text += ", waypoint miss cm: " + ", ".join(
            f"{role} {miss_text(seeds)}" for role, seeds in sorted(got.waypoint_miss.items()))
    return text


def miss_text(seeds: list[list[float]]) -> str:
    """One role's waypoint misses in cm, averaged over seeds, waypoint by waypoint: "1.2/0.8/4.5"."""
    return "/".join(f"{100 * sum(col) / len(col):.1f}" for col in zip(*seeds))


def _above(a: pd.Series, others: list[pd.Series]) -> bool:
    return all(float(a["mean"]) > float(o["mean"]) for o in others)


def _bound(key: Key, evidence: Mapping[Key, Evidence]) -> str | None:
    """Why the run's cell ``key`` is an upper bound (its records' runner and tags), or None."""
    ev = evidence.get(key)
    return (ev.upper_bound if ev is not None else None) or upper_bound(key[1], {})


def gap(first: Key, second: Key, evidence: Mapping[Key, Evidence]) -> Gap | str:
    """The paired cluster bootstrap of the run's gap ``first - second`` (reports/stats.py), or why
    there is none (a cell without per-episode records, or the cells ran different layouts)."""
    tables = []
    for k in (first, second):
        t = evidence[k].table() if k in evidence else "no per-episode records"
        if isinstance(t, str):
            return f"{'/'.join(str(x) for x in k[1:] if x != '')}: {t}"
        tables.append(t)
    try:
        return paired_gap(*tables)
    except ValueError as exc:
        return str(exc)


def gap_text(g: Gap) -> str:
    """"+40.0 [+22.0, +58.0]" (points), or the reason a gap is uninformative."""
    if g.uninformative:
        return f"{100 * g.gap:+.1f} (uninformative: {g.uninformative})"
    return f"{100 * g.gap:+.1f} [{100 * g.lo:+.1f}, {100 * g.hi:+.1f}]"


def _compare(claim: str, first: Key, seconds: list[Key], ours: dict, paper: dict, evidence, name,
             bound_lines: list[Claim]) -> Claim | None:
    """``first`` above every one of ``seconds``, in the paper and in the run (on the cells of
    ``seconds`` that each has, less the run's upper bounds). None where the paper makes no such
    claim (a cell missing, or a tie: the paper orders nothing) or where the run has none of the
    claim's cells. Each of the run's upper bounds among ``seconds`` adds a line to ``bound_lines``."""
    keys = [k for k in seconds if k in paper]
    p_first = paper.get(first)
    if p_first is None or not keys or any(float(paper[k]["mean"]) == float(p_first["mean"]) for k in keys):
        return None
    if first not in ours and not any(k in ours for k in keys):
        return None                                   # nothing of this claim measured: not listed
    p_text = f"{name(first)} {_v(p_first)} vs " + ", ".join(f"{name(k)} {_v(paper[k])}" for k in keys)
    bounds = [k for k in keys if k in ours and _bound(k, evidence)]
    compared = [k for k in keys if k not in bounds]
    if first in ours:
        for k in bounds:
            bound_lines.append(_bound_line(first, k, ours, evidence, name))
    not_counted = (f"{', '.join(name(k) for k in bounds)}: an upper bound here, not counted as a baseline"
                   if bounds else "")
    if not compared:
        return Claim(claim, p_text, "-", "not measured", not_counted)
    p_holds = _above(p_first, [paper[k] for k in compared])
    claim += "" if p_holds else " (the paper: not so)"
    measured = [k for k in compared if k in ours]
    if first not in ours or not measured:
        missing = [name(k) for k in [first, *compared] if k not in ours]
        return Claim(claim, p_text, "-", "not measured", f"no result for {', '.join(missing)}")
    o_text = f"{name(first)} {_v(ours[first])} vs " + ", ".join(f"{name(k)} {_v(ours[k])}" for k in measured)
    if len(measured) < len(compared):
        o_text += f" ({len(measured)} of the paper's {len(compared)} measured)"
    if not_counted:
        o_text += f"; {not_counted}"
    o_holds = _above(ours[first], [ours[k] for k in measured])
    gaps = {k: gap(first, k, evidence) for k in measured}
    one = len(measured) == 1
    g_text = tuple((gap_text(g) if one else f"vs {name(k)} {gap_text(g)}") if isinstance(g, Gap)
                   else (f"not assessed: {g}" if one else f"vs {name(k)} not assessed: {g}")
                   for k, g in gaps.items())
    verdict = "agrees" if o_holds == p_holds else "disagrees"
    p = None
    if all(isinstance(g, Gap) for g in gaps.values()):
        if o_holds:                                   # every gap above zero: the largest p (IUT)
            p = max(g.p for g in gaps.values())
        else:                                         # one of the others at or above first
            against = [gaps[k] for k in measured if float(ours[k]["mean"]) >= float(ours[first]["mean"])]
            shown = [g for g in against if not g.uninformative]
            if not shown:
                verdict = "uninformative"
            p = min(1.0, len(gaps) * min(g.p for g in shown)) if shown else 1.0
    why = ""
    if verdict != "agrees":
        why = "; ".join(e for e in (_outcomes(k, evidence, name) for k in [first, *measured]) if e)
    return Claim(claim, p_text, o_text, verdict, why, gaps=g_text, p=p)


def _bound_line(first: Key, bound: Key, ours: dict, evidence, name) -> Claim:
    """``first`` against the run's upper bound ``bound``: a reference line, not a claim."""
    why = _bound(bound, evidence) or ""
    label = f"the {'scripted ' if why.startswith('scripted programs') else ''}{name(bound)} upper bound"
    text = f"{name(first)} against {label} on {first[2]}, {first[3]} demos"
    g = gap(first, bound, evidence)
    d = float(ours[first]["mean"]) - float(ours[bound]["mean"])
    reading = f"{'below' if d < 0 else 'above' if d > 0 else 'level with'} {label}"
    if isinstance(g, Gap) and not g.uninformative:
        reading += " (its 95% interval " + ("excludes zero)" if g.lo > 0 or g.hi < 0 else "includes zero)")
    return Claim(text, "", f"{name(first)} {_v(ours[first])} vs {name(bound)} {_v(ours[bound])}", reading,
                 evidence=why, gaps=(gap_text(g) if isinstance(g, Gap) else f"not assessed: {g}",),
                 kind="upper_bound")


def claims(agg: pd.DataFrame, paper_agg: pd.DataFrame, evidence: Mapping[Key, Evidence] | None = None,
           labels: Mapping[str, str] | None = None) -> list[Claim]:
    """The paper's orderings checked on ``agg`` (see the module's docstring); only the claims
    that involve at least one cell of the run; then the lines comparing a claim's first cell with
    an upper bound (``kind`` "upper_bound"). The claims' p-values are adjusted as one family (Holm)."""
    ours, paper, labels = _index(agg), _index(paper_agg), labels or {}
    evidence = evidence or {}

    def method(k: Key) -> str:
        return labels.get(k[1], k[1])

    def with_demos(k: Key) -> str:
        return f"{k[3]} demos"

    out: list[Claim] = []
    bound_lines: list[Claim] = []
    tasks = sorted({k[2] for k in paper if k[0] == "sim-results"})
    demos = sorted({k[3] for k in paper if k[0] == "sim-results"})

    def add(c: Claim | None) -> None:
        if c is not None:
            out.append(c)

    def compare(claim: str, first: Key, seconds: list[Key], name) -> Claim | None:
        return _compare(claim, first, seconds, ours, paper, evidence, name, bound_lines)

    for d in demos:                                   # Table 1: VoxAct-B above every baseline
        for t in tasks:
            add(compare(f"VoxAct-B above every baseline on {t}, {d} demos", ("sim-results", OURS, t, d, ""),
                        [("sim-results", b, t, d, "") for b in BASELINES], method))
    for a in ABLATIONS:                               # the ablations: each below VoxAct-B
        for k in sorted(k for k in paper if k[0] == "abl-results" and k[1] == a):
            add(compare(f"VoxAct-B above {labels.get(a, a)} on {k[2]}, {k[3]} demos",
                        (k[0], OURS, k[2], k[3], k[4]), [k], method))
    for m in sorted({k[1] for k in paper if k[0] == "sim-results"}):     # 100 demos above 10
        for t in tasks:
            add(compare(f"{labels.get(m, m)}: 100 demos above 10 on {t}", ("sim-results", m, t, 100, ""),
                        [("sim-results", m, t, 10, "")], with_demos))
    for k in sorted(k for k in paper if k[0] == "multi-task-results" and k[1] == OURS):   # multi-task
        add(compare(f"Multi-task VoxAct-B above multi-task ACT on {k[2]}", k, [(k[0], "act", k[2], k[3], k[4])],
                    method))

    def variant(k: Key) -> str:
        return VARIANT_NAMES.get((k[0], k[4]), k[4] or "default")
    for table, better, worse, words in APPENDIX_PAIRS:    # the appendix: one variant above another
        for k in sorted(k for k in paper if k[0] == table and k[4] == better):
            add(compare(f"{labels.get(k[1], k[1])}: {words} on {k[2]}", k, [(k[0], k[1], k[2], k[3], worse)],
                        variant))
    for k in sorted(k for k in paper if k[0] == "new-appearances" and k[1] == OURS):    # new appearances
        add(compare(f"VoxAct-B above ACT on {k[2]} with new appearances", k, [(k[0], "act", k[2], k[3], k[4])],
                    method))
    return _holm(out) + bound_lines


def _holm(rows: list[Claim]) -> list[Claim]:
    """The claims with their p-values adjusted as one family (Holm) and their noise named."""
    tested = [i for i, c in enumerate(rows) if c.p is not None]
    adjusted = dict(zip(tested, holm([rows[i].p for i in tested]), strict=True))
    out = []
    for i, c in enumerate(rows):
        if i in adjusted:
            noise = "" if c.verdict == "uninformative" else "beyond" if adjusted[i] < ALPHA else "within"
            c = replace(c, p_holm=adjusted[i], noise=noise)
        out.append(c)
    return out


def family_size(rows: list[Claim]) -> int:
    """How many claims the Holm correction of ``rows`` spans (those with a p-value)."""
    return sum(r.kind == "claim" and r.p is not None for r in rows)


def method_text(rows: list[Claim]) -> str:
    """The two sentences under the ordering table: what the intervals resample, and what
    "uninformative" means."""
    m = family_size(rows)
    return (f"Each gap (points, first cell minus the other) has a 95% interval from a paired cluster bootstrap "
            f"({N_BOOT:,} draws, generator seed {BOOT_SEED}): each draw resamples the test layouts (episode "
            f"seeds), the same layouts for both cells, and each cell's training seeds as clusters; a verdict "
            f"is beyond noise when its p-value (for \"above every\", the largest of its gaps'; for a reversal, "
            f"the smallest of the reversed gaps' times the number of gaps) stays below {ALPHA:.0%} after Holm's "
            f"correction over the family of this page's {m} claim{'s' if m != 1 else ''} with per-episode records, "
            f"and a cell with one training seed adds no seed-to-seed spread. A gap is uninformative where no "
            f"layout separates the two cells (both at 0%, both at 100%, or the same outcome on every layout), "
            f"so the data can show no difference; upper bounds (the scripted expert, VoxPoser with scripted "
            f"programs: a perfect LLM) are never baselines, and their lines compare with a reference, "
            f"outside the family.")


def _p_text(c: Claim) -> str:
    return "-" if c.p_holm is None else f"{c.p_holm:.4f}" if c.p_holm < 0.001 else f"{c.p_holm:.3f}"


COLUMNS = ("Claim", "The paper", "This run", "Gap (points), 95% interval", "Holm p", "Verdict", "Evidence")
# widths as fractions of the landscape page's line (they and the column gaps fill it)
WIDTHS = (0.13, 0.15, 0.16, 0.14, 0.05, 0.08, 0.225)
BOUND_COLUMNS = ("Comparison with an upper bound (not a claim of the paper)", "This run",
                 "Gap (points), 95% interval", "Reading", "Why an upper bound")
BOUND_WIDTHS = (0.22, 0.22, 0.16, 0.17, 0.165)


def _colspec(widths: Sequence[float]) -> str:
    cols = [rf">{{\raggedright}}p{{{w}\linewidth}}" for w in widths[:-1]]
    return "@{}" + "".join(cols) + rf">{{\raggedright\arraybackslash}}p{{{widths[-1]}\linewidth}}@{{}}"


def _longtable(columns: Sequence[str], widths: Sequence[float], body: list[str], caption: str = "",
               label: str = "") -> list[str]:
    header = " & ".join(rf"\textbf{{{escape_latex(c)}}}" for c in columns) + r" \\"
    n = len(columns)
    return [
        rf"\begin{{longtable}}{{{_colspec(widths)}}}",
        *([rf"\caption{{{caption}}}" + (rf"\label{{{label}}}" if label else "") + r"\\"] if caption else []),
        r"\toprule", header, r"\midrule", r"\endfirsthead",
        rf"\multicolumn{{{n}}}{{@{{}}l}}{{\emph{{(continued)}}}}\\", r"\toprule", header, r"\midrule", r"\endhead",
        r"\bottomrule", r"\endlastfoot",
        *body, r"\end{longtable}"]


def render_claims_tex(rows: list[Claim]) -> str:
    """The claims as a LaTeX long table on landscape pages at 8 pt (``longtable``, ``pdflscape``):
    the measured ones as rows, the two sentences of the method under them, the lines comparing
    with an upper bound, and the claims the run has no cells for listed at the end."""
    claims_ = [r for r in rows if r.kind == "claim"]
    measured = [r for r in claims_ if r.verdict != "not measured"]
    bounds = [r for r in rows if r.kind == "upper_bound"]

    def gaps(r: Claim) -> str:
        return r"\newline ".join(escape_latex(g) for g in r.gaps) or "-"

    body = [" & ".join((escape_latex(r.claim), escape_latex(r.paper), escape_latex(r.ours), gaps(r),
                        _p_text(r), escape_latex(r.shown_verdict), escape_latex(r.evidence or "-"))) + r" \\"
            for r in measured]
    bound_body = [" & ".join((escape_latex(r.claim), escape_latex(r.ours), gaps(r), escape_latex(r.verdict),
                              escape_latex(r.evidence))) + r" \\" for r in bounds]
    unmeasured = [f"{r.claim} ({r.evidence})" if r.evidence else r.claim for r in claims_
                  if r.verdict == "not measured"]
    summary = verdict_summary(rows)
    caption = (f"Where this run's ordering of methods agrees with the paper's ({escape_latex(summary or 'no claims')}). "
               r"Evidence: the test outcomes of the cells a disagreement involves and their waypoint misses "
               r"(median cm from each expert waypoint, in order, to the nearest point the role's arm reached).")
    return "\n".join([
        r"\begin{landscape}", r"\footnotesize", r"\setlength{\tabcolsep}{3pt}", r"\setlength{\LTcapwidth}{\linewidth}",
        r"\setlength{\LTleft}{0pt}", r"\setlength{\LTright}{0pt}",
        *_longtable(COLUMNS, WIDTHS, body, caption, f"tab:{CLAIMS_ID}"),
        r"\par\noindent " + re.sub(r'"([^"]*)"', r"``\1''", escape_latex(method_text(rows))),
        *([r"\par\bigskip\noindent\textbf{Upper bounds: references, not claims of the paper.}",
           *_longtable(BOUND_COLUMNS, BOUND_WIDTHS, bound_body)] if bounds else []),
        *([r"\par\smallskip\noindent Not measured: " + escape_latex("; ".join(unmeasured)) + "."]
          if unmeasured else []),
        r"\end{landscape}", ""])


def verdict_summary(rows: list[Claim]) -> str:
    """"2 agree (1 of them beyond noise), 4 disagree (4 of them beyond noise), 1 uninformative,
    16 not measured"."""
    parts = []
    claims_ = [r for r in rows if r.kind == "claim"]
    for v, word in (("agrees", "agree"), ("disagrees", "disagree"), ("uninformative", "uninformative"),
                    ("not measured", "not measured")):
        got = [r for r in claims_ if r.verdict == v]
        if not got:
            continue
        beyond = sum(r.noise == "beyond" for r in got)
        known = sum(bool(r.noise) for r in got)
        parts.append(f"{len(got)} {word}" + (f" ({beyond} of them beyond noise)" if known else ""))
    return ", ".join(parts)


def render_claims_markdown(rows: list[Claim]) -> str:
    """The claims as a Markdown table, the method's sentences under it, then the upper-bound lines."""
    claims_ = [r for r in rows if r.kind == "claim"]
    bounds = [r for r in rows if r.kind == "upper_bound"]
    lines = ["| claim | the paper | this run | gap (points), 95% interval | Holm p | verdict | evidence |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r.claim} | {r.paper} | {r.ours} | {'; '.join(r.gaps) or '-'} | {_p_text(r)} | {r.shown_verdict} "
              f"| {r.evidence or '-'} |" for r in claims_]
    lines += ["", method_text(rows)]
    if bounds:
        lines += ["", "| comparison with an upper bound (not a claim of the paper) | this run | "
                      "gap (points), 95% interval | reading | why an upper bound |", "|---|---|---|---|---|"]
        lines += [f"| {r.claim} | {r.ours} | {'; '.join(r.gaps)} | {r.verdict} | {r.evidence} |" for r in bounds]
    return "\n".join(lines)
