"""The report as web pages a browser opens from the run folder: ``index.html`` (the tables as
HTML, every figure's PNG, every evaluation video) and ``gallery.html`` (per cell and task one
success and one failure: first frame, last frame, the video). Pages link to the run's files by
relative paths (the report folder is ``RUN/report`` by default), so the folder can be moved or
served as it is; every file is written atomically.

Each table says what its numbers stand on, read off its cells (never the sweep's spec): every
cell its training seeds (``n=``), the table its profile with each method's training steps (its
test records' configurations), its test episodes per seed, the stand-ins by what they replace,
and its upper bounds, which are reference rows below the others (the scripted expert, VoxPoser's
scripted programs: never a baseline). With the paper's cells (``--compare-paper``) each cell
shows the paper's value beneath it. A cell that is not one clean commit's code carries the
section mark, with what differs beneath the table.
"""
from __future__ import annotations

import html
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import quote

import pandas as pd

from tasks.atomic import atomic_write

from .captions import caption_facts
from .data import REFERENCE_METHODS
from .figures import is_upper_bound, method_name
from .layouts import TABLE_SPECS, TASK_NAMES

STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1500px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.0em; margin-bottom: 0.3em; }
table.results { border-collapse: collapse; font-size: 0.85em; margin-bottom: 1em; }
table.results th, table.results td { border: 1px solid #bbb; padding: 2px 6px; text-align: right; }
table.results th { background: #eee; } table.results td.method, table.results th:first-child { text-align: left; }
table.results tr.reference td { font-style: italic; background: #f6f6f6; color: #444; }
table.results .n { color: #777; font-size: 0.85em; } table.results .paper { display: block; color: #2a5db0; font-size: 0.85em; }
table.results .mark { color: #b05000; cursor: help; }
p.facts { font-size: 0.8em; color: #333; max-width: 1100px; margin: 0.2em 0 0.3em 0; }
figure { display: inline-block; margin: 0.4em; vertical-align: top; }
figure img { max-width: min(100%, 640px); max-height: 900px; border: 1px solid #ddd; }
figcaption { font-size: 0.8em; color: #555; }
.videos { display: flex; flex-wrap: wrap; gap: 0.6em; }
.video { border: 1px solid #ddd; padding: 0.3em; font-size: 0.8em; }
.video video { display: block; width: 432px; }
.ok { color: #1a7f1a; font-weight: bold; } .bad { color: #c02020; font-weight: bold; }
.gallery td { vertical-align: top; padding: 0.3em; font-size: 0.8em; }
table.gallery { table-layout: fixed; width: 100%; } table.gallery th:first-child { width: 16%; }
table.gallery td:first-child { overflow-wrap: anywhere; }
.gallery img { width: 100%; max-width: 400px; display: block; } .pair { display: flex; gap: 0.4em; }
.pair div { flex: 1; }
.voxels img { width: 110px; display: inline-block; }
"""


def _href(path: str) -> str:
    return html.escape(quote(path), quote=True)


PROVENANCE_MARK = "&sect;"


def _fmt(rec: pd.Series) -> str:
    text = f"{rec['mean']:.1f}"
    if int(rec.get("n_seeds", 1) or 1) > 1 and pd.notna(rec.get("std")):
        text += f" &plusmn; {rec['std']:.1f}"
    return text


def _cell(rec: pd.Series, paper: pd.Series | None, compare: bool) -> str:
    """A cell: mean (&plusmn; std), its training seeds (or "1 eval." for a method that trains
    nothing), the section mark with what differs, and the paper's value beneath (``compare``)."""
    text = _fmt(rec)
    trains = bool(rec.get("trains", True))
    text += f" <span class=\"n\">{'n=' + str(int(rec['n_seeds'])) if trains else '1 eval.'}</span>"
    if bool(rec.get("mixed_provenance", False)):
        text += (f" <span class=\"mark\" title=\"{html.escape(str(rec.get('provenance_note') or ''), quote=True)}\">"
                 f"{PROVENANCE_MARK}</span>")
    if compare:
        text += (f" <span class=\"paper\">paper {paper['mean']:.1f}</span>" if paper is not None
                 else " <span class=\"paper\">paper &ndash;</span>")
    return f"<td>{text}</td>"


def _row_label(table_id: str, method: str, variant: str, labels: Mapping[str, str] | None) -> tuple[str, bool]:
    """A row's label: the table layout's own for that row (reports/layouts.py, its LaTeX made
    text: "Latest checkpoints", "VoxAct-B, estimated α"), else the method's; and whether the
    label names the row's setting (else the variant follows it in brackets)."""
    spec = TABLE_SPECS.get(table_id)
    for row in spec.rows if spec else ():
        if row.method == method and row.label and (row.variant is None or row.variant == variant):
            text = row.label.replace(r"$\alpha$", "\u03b1").replace("$", "").replace("\\", "")
            return text, row.variant is not None
    return (labels or {}).get(method, method), False


def _is_reference(method: str, rows: pd.DataFrame) -> bool:
    """The rows shown below the others: the bounds (expert, noop) and every upper bound."""
    return method in REFERENCE_METHODS or is_upper_bound(rows)


def table_html(agg: pd.DataFrame, table_id: str, labels: Mapping[str, str] | None = None,
               paper_agg: pd.DataFrame | None = None) -> str:
    """One paper table's cells of ``agg`` (:func:`reports.data.aggregate`) as an HTML table: a
    row per method (and variant), named with its stand-ins and upper bound, a column per task
    and demo count, the mean success in percent (&plusmn; the standard deviation over seeds
    where there are several) and the cell's training seeds; the reference rows (the bounds and
    the upper bounds) last, in italics; with ``paper_agg`` (the paper's cells), the paper's value
    beneath each cell of a row the paper has ("&ndash;" where it has not that cell)."""
    t = agg[agg["table"] == table_id]
    if t.empty:
        return ""
    paper = paper_agg[paper_agg["table"] == table_id] if paper_agg is not None else None
    compare = paper is not None and not paper.empty
    cols = sorted(dict.fromkeys(zip(t["task"], t["demos"])), key=lambda c: (list(TASK_NAMES).index(c[0])
                                                                          if c[0] in TASK_NAMES else 99, c))
    rows = list(dict.fromkeys(zip(t["method"], t["variant"])))
    rows.sort(key=lambda r: _is_reference(r[0], t[t["method"] == r[0]]))      # stable: references last
    head = "".join(f"<th>{html.escape(TASK_NAMES.get(task, task))}<br>{int(d)} demos</th>" for task, d in cols)
    body = []
    for method, variant in rows:
        own = t[t["method"] == method]
        reference = _is_reference(method, own)
        extra = ("reference, not in the paper",) if method in REFERENCE_METHODS else ()
        label, setting = _row_label(table_id, method, variant, labels)
        name = (method_name(method, {method: label}, own[own["variant"] == variant], extra)
                + (f" [{variant}]" if variant and not setting else ""))
        in_paper = compare and bool(((paper["method"] == method) & (paper["variant"] == variant)).any())
        cells = []
        for task, d in cols:
            sel = t[(t["method"] == method) & (t["variant"] == variant) & (t["task"] == task) & (t["demos"] == d)]
            p = (paper[(paper["method"] == method) & (paper["variant"] == variant) & (paper["task"] == task)
                       & (paper["demos"] == d)] if compare else None)
            if len(sel):    # the paper's value beside every row it has (an upper bound's too)
                cells.append(_cell(sel.iloc[0], p.iloc[0] if p is not None and len(p) else None, in_paper))
            else:
                cells.append("<td>&ndash;</td>")
        row_class = ' class="reference"' if reference else ""
        body.append(f"<tr{row_class}><td class=\"method\">{html.escape(name)}</td>{''.join(cells)}</tr>")
    return (f"<table class=\"results\" id=\"table-{html.escape(table_id)}\"><thead><tr><th>method</th>{head}"
            f"</tr></thead><tbody>{''.join(body)}</tbody></table>")


def _span(values: Sequence[int]) -> str:
    got = sorted(set(values))
    return "" if not got else str(got[0]) if len(got) == 1 else f"{got[0]}&ndash;{got[-1]}"


def table_facts(agg: pd.DataFrame, table_id: str, labels: Mapping[str, str] | None = None,
                paper_agg: pd.DataFrame | None = None,
                paper_configs: Mapping[str, Mapping[str, object]] | None = None) -> str:
    """What a table's numbers stand on, as one paragraph: the PDF caption's facts
    (:func:`reports.captions.caption_facts`: the seeds and test episodes its cells have, each
    method's profile with its training steps and parameters, the upper bounds), the stand-ins by
    the names its rows carry, the paper's seeds (``paper_agg``) and what the section mark says."""
    t = agg[agg["table"] == table_id]
    if t.empty:
        return ""
    facts = caption_facts(t, labels=labels, paper_configs=paper_configs)
    parts = [html.escape(facts.seeds_sentence(" as n=")).replace(", mean over", ", mean &plusmn; standard deviation over", 1)]
    parts += [html.escape(s) for s in (facts.profile_sentence(), facts.upper_bound_sentence(),
                                       facts.choice_sentence()) if s]
    if facts.untrained:
        parts.append("A method that trains nothing has one evaluation (&ldquo;1 eval.&rdquo;), no training seeds.")
    if facts.stand_ins:          # the rows name them by their short names, not the PDF's letters
        parts.append("Stand-ins: " + "; ".join(f"<b>{html.escape(n.short)}</b>: {html.escape(n.long)}"
                                                 for n in facts.stand_ins) + ".")
    if paper_agg is not None:
        paper = paper_agg[paper_agg["table"] == table_id]
        if len(paper):
            parts.append(f"Beneath each cell: the paper's value (mean over {_span([int(n) for n in paper['n_seeds']])} "
                         "training seeds; &ndash; where the paper has none).")
    notes = sorted({str(v) for v, m in zip(t["provenance_note"].fillna(""), t["mixed_provenance"]) if m and str(v)})
    if notes:
        parts.append(f"{PROVENANCE_MARK} not traceable to one clean commit's code: {html.escape('; '.join(notes))}.")
    return f"<p class=\"facts\" id=\"facts-{html.escape(table_id)}\">{' '.join(parts)}</p>"


def _outcome(v: Mapping) -> str:
    return ("<span class=\"ok\">success</span>" if v.get("success")
            else f"<span class=\"bad\">{html.escape(str(v.get('failure', 'failure')))}</span>")


def _video_block(v: Mapping) -> str:
    vox = v.get("voxels") or []
    links = (" &middot; voxel grids: " + " ".join(f"<a href=\"{_href(p)}\">{i + 1}</a>" for i, p in enumerate(vox))
             if vox else "")
    return (f"<div class=\"video\"><video controls muted preload=\"metadata\" src=\"{_href(v['video'])}\" "
            f"poster=\"{_href(v['first'])}\"></video>{html.escape(str(v.get('task', '')))} episode "
            f"{int(v.get('episode', 0))} (seed {v.get('seed')}, {html.escape(str(v.get('acting_arm', '')))} acting): "
            f"{_outcome(v)}, {int(v.get('frames', 0))} frames{links}</div>")


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n{body}\n</body></html>\n")


def gallery_html(videos: Sequence[Mapping], title: str) -> str:
    """Per (cell, task) the first success and the first failure among its videos."""
    groups: dict[tuple[str, str], list[Mapping]] = {}
    for v in videos:
        groups.setdefault((str(v.get("cell", "")), str(v.get("task", ""))), []).append(v)
    rows = []
    for (cell, task), vs in groups.items():
        picks = [next((v for v in vs if v.get("success")), None), next((v for v in vs if not v.get("success")), None)]
        tds = []
        for kind, v in zip(("success", "failure"), picks):
            if v is None:
                tds.append(f"<td>no {kind} among the recorded episodes</td>")
                continue
            vox = v.get("voxels") or []
            grids = ("<div class=\"voxels\">" + "".join(f"<a href=\"{_href(p)}\"><img src=\"{_href(p)}\" "
                                                        f"alt=\"voxel grid {i + 1}\"></a>" for i, p in enumerate(vox[:4]))
                     + "</div>") if vox else ""
            tds.append(f"<td>{_outcome(v)} &middot; episode {int(v.get('episode', 0))} (seed {v.get('seed')}) &middot; "
                       f"<a href=\"{_href(v['video'])}\">video</a><div class=\"pair\"><div>first frame"
                       f"<img src=\"{_href(v['first'])}\" alt=\"first frame\"></div><div>last frame"
                       f"<img src=\"{_href(v['last'])}\" alt=\"last frame\"></div></div>{grids}</td>")
        rows.append(f"<tr><td><b>{html.escape(cell)}</b><br>{html.escape(task)}</td>{''.join(tds)}</tr>")
    body = (f"<h1>{html.escape(title)}: gallery</h1><p><a href=\"index.html\">&larr; the report</a></p>"
            + (f"<table class=\"gallery\"><tr><th>cell</th><th>a success</th><th>a failure</th></tr>{''.join(rows)}"
               "</table>" if rows else "<p>No evaluation videos in this run (<code>evaluation.videos: K</code> "
                                       "in the sweep records them).</p>"))
    return _page(f"{title}: gallery", body)


def write_pages(out_dir: Path | str, *, agg: pd.DataFrame, table_ids: Sequence[str],
                figures: Mapping[str, Path], videos: Sequence[Mapping] = (), labels: Mapping[str, str] | None = None,
                title: str = "report", captions: Mapping[str, str] | None = None,
                paper_agg: pd.DataFrame | None = None,
                paper_configs: Mapping[str, Mapping[str, object]] | None = None) -> list[Path]:
    """Writes ``index.html`` and ``gallery.html`` into ``out_dir``; ``figures``: name -> PNG
    (in ``out_dir``), ``videos``: :func:`reports.runfolder.load_videos` of the run folders, their
    paths relative to ``out_dir``; ``paper_agg`` (the paper's cells) sets the paper's values
    beside the tables' cells; ``paper_configs`` (runner -> its paper profile's configuration)
    the paper profile's steps beside each row's."""
    out = Path(out_dir)
    parts = [f"<h1>{html.escape(title)}</h1>",
             "<p>" + " &middot; ".join(x for x in (
                 "<a href=\"#tables\">tables</a>", "<a href=\"#figures\">figures</a>",
                 "<a href=\"#videos\">videos</a>", "<a href=\"gallery.html\">gallery</a>",
                 "<a href=\"tables.pdf\">tables.pdf</a>" if (out / "tables.pdf").is_file() else "") if x) + "</p>",
             "<h2 id=\"tables\">Tables (test success, %)</h2>"]
    for tid in table_ids:
        t = table_html(agg, tid, labels, paper_agg)
        if t:
            parts.append(f"<h3>{html.escape(tid)}</h3>{t}{table_facts(agg, tid, labels, paper_agg, paper_configs)}")
    parts.append("<h2 id=\"figures\">Figures</h2>")
    for name, png in figures.items():
        rel = os.path.relpath(Path(png).resolve(), out.resolve()).replace(os.sep, "/")
        cap = html.escape((captions or {}).get(name, name.replace("_", " ")))
        parts.append(f"<figure><a href=\"{_href(rel)}\"><img src=\"{_href(rel)}\" alt=\"{cap}\"></a>"
                     f"<figcaption>{cap}</figcaption></figure>")
    if not figures:
        parts.append("<p>No figure has data in this run.</p>")
    parts.append("<h2 id=\"videos\">Evaluation videos</h2>")
    by_cell: dict[str, list[Mapping]] = {}
    for v in videos:
        by_cell.setdefault(str(v.get("cell", "")), []).append(v)
    for cell, vs in by_cell.items():
        parts.append(f"<h3>{html.escape(cell)}</h3><div class=\"videos\">{''.join(_video_block(v) for v in vs)}</div>")
    if not videos:
        parts.append("<p>No evaluation videos in this run (<code>evaluation.videos: K</code> in the sweep, or "
                     "<code>harness eval --video DIR</code>).</p>")
    index = out / "index.html"
    gallery = out / "gallery.html"
    atomic_write(index, _page(title, "\n".join(parts)))
    atomic_write(gallery, gallery_html(videos, title))
    return [index, gallery]


def run_title(run_dir: Path | str | Sequence[Path | str] | None) -> str:
    """The sweep's name (plan.json), else the folder's; several folders' names joined by " + "."""
    if run_dir is None:
        return "report"
    if not isinstance(run_dir, (str, Path)):
        return " + ".join(run_title(r) for r in run_dir) or "report"
    try:
        return str(json.loads((Path(run_dir) / "plan.json").read_text())["name"])
    except (OSError, ValueError, KeyError, TypeError):
        return Path(run_dir).name
