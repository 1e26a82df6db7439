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
``not measured``  the run lacks a cell the claim needs.

A comparison is "above" when the first mean is strictly higher; with a spread over seeds the
row shows each mean with its seed count, so a reader can see how close a call is.

Each measured verdict also says whether it stands beyond the test episodes' noise: a gap
between two of the run's cells counts when its 95% interval excludes zero (Newcombe's hybrid
score interval for a difference of two proportions, over each cell's test episodes pooled
across its seeds; it leaves seed-to-seed spread out, so with one seed it is the whole noise a
run can show, with several an optimistic one). ``agrees`` is beyond noise when every gap it rests
on is; ``disagrees`` when one cell sits beyond noise on the wrong side. Otherwise the call is
"within noise": 25 episodes give a success rate a standard error of up to 10 points.
"""
from __future__ import annotations

import json
from collections import Counter
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from .data import run_folders
from .tables import escape_latex


CLAIMS_ID = "ordering"
BASELINES = ("diffusion_policy", "act", "voxposer", "bimanual_peracts")
ABLATIONS = ("voxact_b_wo_vlm", "voxact_b_wo_sam", "voxact_b_wo_acting_stabilizing", "voxact_b_wo_arm_id")
OURS = "voxact_b"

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
    claim: str          # what the paper says, in words
    paper: str          # the paper's numbers behind it
    ours: str           # the run's numbers
    verdict: str        # "agrees" | "disagrees" | "not measured"
    evidence: str = ""  # for a disagreement: the outcomes and waypoint misses of the cells involved
    noise: str = ""     # a measured verdict: "beyond" or "within" the test episodes' noise; "" unknown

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
    waypoint, metres; absent in old records)."""
    outcomes: Counter = field(default_factory=Counter)
    waypoint_miss: dict[str, list[list[float]]] = field(default_factory=dict)


def cell_evidence(run_dir: Path | str | Sequence[Path | str]) -> dict[Key, Evidence]:
    """Per cell, the evidence of its test episodes (results.parquet's ``failures`` and
    ``waypoint_miss``), summed over the run folders when several are given."""
    out: dict[Key, Evidence] = {}
    for run in run_folders(run_dir):
        _add_evidence(out, run / "results" / "results.parquet")
    return out


def _add_evidence(out: dict[Key, Evidence], path: Path) -> None:
    if not path.is_file():
        return
    df = pd.read_parquet(path)
    if "failures" not in df.columns:
        return
    if "split" in df.columns:
        df = df[df["split"] == "test"]
    for _, r in df.iterrows():
        if isinstance(r["failures"], str) and r["failures"]:
            key = (str(r["table"]), str(r["method"]), str(r["task"]), int(r["demos"]),
                   "" if pd.isna(r["variant"]) else str(r["variant"]))
            ev = out.setdefault(key, Evidence())
            ev.outcomes.update(json.loads(r["failures"]))
            add_misses(ev.waypoint_miss, r.get("waypoint_miss"))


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


def wilson(successes: float, n: float, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a proportion (95% at the default z)."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def gap_interval(a: pd.Series, b: pd.Series) -> tuple[float, float] | None:
    """95% interval of the success-rate gap a - b (fractions), Newcombe's hybrid score method
    over each cell's test episodes (``n_episodes``); None where a cell does not say how many."""
    na, nb = float(a.get("n_episodes", math.nan)), float(b.get("n_episodes", math.nan))
    if not (na > 0 and nb > 0):
        return None
    pa, pb = float(a["mean"]) / 100.0, float(b["mean"]) / 100.0
    (la, ua), (lb, ub) = wilson(round(pa * na), na), wilson(round(pb * nb), nb)
    pa, pb = round(pa * na) / na, round(pb * nb) / nb
    d = pa - pb
    return d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2), d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)


def _noise(first: pd.Series, others: list[pd.Series], holds: bool) -> str:
    """"beyond" when the run's call (``holds``: first above every one of ``others``) stands
    beyond the test episodes' noise, "within" when not, "" when a cell lacks its episode count."""
    gaps = [gap_interval(first, o) for o in others]
    if any(g is None for g in gaps):
        return ""
    if holds:
        return "beyond" if all(lo > 0 for lo, _ in gaps) else "within"
    return "beyond" if any(hi < 0 for _, hi in gaps) else "within"


def _compare(claim: str, first: Key, seconds: list[Key], ours: dict, paper: dict, evidence,
             name) -> Claim | None:
    """``first`` above every one of ``seconds``, in the paper and in the run (on the cells of
    ``seconds`` that each has). None where the paper makes no such claim (a cell missing, or a
    tie: the paper orders nothing) or where the run has none of the claim's cells."""
    keys = [k for k in seconds if k in paper]
    p_first = paper.get(first)
    if p_first is None or not keys or any(float(paper[k]["mean"]) == float(p_first["mean"]) for k in keys):
        return None
    if first not in ours and not any(k in ours for k in keys):
        return None                                   # nothing of this claim measured: not listed
    p_text = f"{name(first)} {_v(p_first)} vs " + ", ".join(f"{name(k)} {_v(paper[k])}" for k in keys)
    p_holds = _above(p_first, [paper[k] for k in keys])
    claim += "" if p_holds else " (the paper: not so)"
    measured = [k for k in keys if k in ours]
    if first not in ours or not measured:
        missing = [name(k) for k in [first, *keys] if k not in ours]
        return Claim(claim, p_text, "-", "not measured", f"no result for {', '.join(missing)}")
    o_text = f"{name(first)} {_v(ours[first])} vs " + ", ".join(f"{name(k)} {_v(ours[k])}" for k in measured)
    if len(measured) < len(keys):
        o_text += f" ({len(measured)} of the paper's {len(keys)} measured)"
    o_holds = _above(ours[first], [ours[k] for k in measured])
    noise = _noise(ours[first], [ours[k] for k in measured], o_holds)
    if o_holds == p_holds:
        return Claim(claim, p_text, o_text, "agrees", noise=noise)
    why = "; ".join(e for e in (_outcomes(k, evidence, name) for k in [first, *measured]) if e)
    return Claim(claim, p_text, o_text, "disagrees", why, noise=noise)


def claims(agg: pd.DataFrame, paper_agg: pd.DataFrame, evidence: Mapping[Key, Evidence] | None = None,
           labels: Mapping[str, str] | None = None) -> list[Claim]:
    """The paper's orderings checked on ``agg`` (see the module's docstring); only the claims
    that involve at least one cell of the run."""
    ours, paper, labels = _index(agg), _index(paper_agg), labels or {}
    evidence = evidence or {}

    def method(k: Key) -> str:
        return labels.get(k[1], k[1])

    def with_demos(k: Key) -> str:
        return f"{k[3]} demos"

    out: list[Claim] = []
    tasks = sorted({k[2] for k in paper if k[0] == "sim-results"})
    demos = sorted({k[3] for k in paper if k[0] == "sim-results"})

    def add(c: Claim | None) -> None:
        if c is not None:
            out.append(c)

    for d in demos:                                   # Table 1: VoxAct-B above every baseline
        for t in tasks:
            add(_compare(f"VoxAct-B above every baseline on {t}, {d} demos", ("sim-results", OURS, t, d, ""),
                         [("sim-results", b, t, d, "") for b in BASELINES], ours, paper, evidence, method))
    for a in ABLATIONS:                               # the ablations: each below VoxAct-B
        for k in sorted(k for k in paper if k[0] == "abl-results" and k[1] == a):
            add(_compare(f"VoxAct-B above {labels.get(a, a)} on {k[2]}, {k[3]} demos",
                         (k[0], OURS, k[2], k[3], k[4]), [k], ours, paper, evidence, method))
    for m in sorted({k[1] for k in paper if k[0] == "sim-results"}):     # 100 demos above 10
        for t in tasks:
            add(_compare(f"{labels.get(m, m)}: 100 demos above 10 on {t}", ("sim-results", m, t, 100, ""),
                         [("sim-results", m, t, 10, "")], ours, paper, evidence, with_demos))
    for k in sorted(k for k in paper if k[0] == "multi-task-results" and k[1] == OURS):   # multi-task
        add(_compare(f"Multi-task VoxAct-B above multi-task ACT on {k[2]}", k, [(k[0], "act", k[2], k[3], k[4])],
                     ours, paper, evidence, method))

    def variant(k: Key) -> str:
        return VARIANT_NAMES.get((k[0], k[4]), k[4] or "default")
    for table, better, worse, words in APPENDIX_PAIRS:    # the appendix: one variant above another
        for k in sorted(k for k in paper if k[0] == table and k[4] == better):
            add(_compare(f"{labels.get(k[1], k[1])}: {words} on {k[2]}", k, [(k[0], k[1], k[2], k[3], worse)],
                         ours, paper, evidence, variant))
    for k in sorted(k for k in paper if k[0] == "new-appearances" and k[1] == OURS):    # new appearances
        add(_compare(f"VoxAct-B above ACT on {k[2]} with new appearances", k, [(k[0], "act", k[2], k[3], k[4])],
                     ours, paper, evidence, method))
    return out


def render_claims_tex(rows: list[Claim]) -> str:
    """The claims as a LaTeX table (a page of the report's PDF): the measured ones as rows, the
    ones the run has no cells for listed below it (a row each would run off the page)."""
    measured = [r for r in rows if r.verdict != "not measured"]
    body = [" & ".join(escape_latex(x) for x in (r.claim, r.paper, r.ours, r.shown_verdict, r.evidence)) + r" \\"
            for r in measured]
    unmeasured = [f"{r.claim} ({r.evidence})" if r.evidence else r.claim for r in rows if r.verdict == "not measured"]
    summary = verdict_summary(rows)
    # the table and the list go into a box, scaled down to the page where they would run off it
    # (one page a table: the report's PNG pages are one per table)
    return "\n".join([
        r"\begin{table}[h]", r"\centering", r"\scriptsize",
        r"\ifdefined\orderingbox\else\newsavebox{\orderingbox}\fi",
        r"\begin{lrbox}{\orderingbox}\begin{minipage}{17.5cm}\centering",
        r"\begin{tabular}{>{\raggedright}p{3.4cm}>{\raggedright}p{3.4cm}>{\raggedright}p{3.4cm}>{\raggedright}p{1.5cm}>{\raggedright\arraybackslash}p{4.2cm}}",
        r"\toprule", r"Claim & The paper & This run & Verdict & Evidence \\", r"\midrule",
        *body, r"\bottomrule", r"\end{tabular}",
        *([r"\par\smallskip\raggedright Not measured: " + escape_latex("; ".join(unmeasured)) + "."]
          if unmeasured else []),
        r"\end{minipage}\end{lrbox}",
        r"\ifdim\dimexpr\ht\orderingbox+\dp\orderingbox\relax>0.8\textheight",
        r"\resizebox*{!}{0.8\textheight}{\usebox{\orderingbox}}\else\usebox{\orderingbox}\fi",
        (rf"\caption{{Where this run's ordering of methods agrees with the paper's ({summary or 'no claims'}). "
         r"Evidence: the test outcomes of the cells a disagreement involves and their waypoint misses "
         r"(median cm from each expert waypoint, in order, to the nearest point the role's arm reached). "
         r"Beyond noise: every gap the verdict rests on has a 95\% interval over the pooled test episodes "
         r"(Newcombe) that excludes zero; seed-to-seed spread is not in it.}"),
        rf"\label{{tab:{CLAIMS_ID}}}", r"\end{table}", ""])


def verdict_summary(rows: list[Claim]) -> str:
    """"2 agree (1 beyond the test episodes' noise), 4 disagree (4 beyond), 16 not measured"."""
    parts = []
    for v, word in (("agrees", "agree"), ("disagrees", "disagree"), ("not measured", "not measured")):
        got = [r for r in rows if r.verdict == v]
        if not got:
            continue
        beyond = sum(r.noise == "beyond" for r in got)
        known = sum(bool(r.noise) for r in got)
        parts.append(f"{len(got)} {word}" + (f" ({beyond} of them beyond the test episodes' noise)" if known else ""))
    return ", ".join(parts)


def render_claims_markdown(rows: list[Claim]) -> str:
    lines = ["| claim | the paper | this run | verdict | evidence |", "|---|---|---|---|---|"]
    lines += [f"| {r.claim} | {r.paper} | {r.ours} | {r.shown_verdict} | {r.evidence or '-'} |" for r in rows]
    return "\n".join(lines)

