"""The report as web pages a browser opens from the run folder: ``index.html`` (the tables as
HTML, every figure's PNG, every evaluation video) and ``gallery.html`` (per cell and task one
success and one failure: first frame, last frame, the video). Pages link to the run's files by
relative paths (the report folder is ``RUN/report`` by default), so the folder can be moved or
served as it is; every file is written atomically.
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

from .tables import TASK_NAMES

STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1500px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.0em; margin-bottom: 0.3em; }
table.results { border-collapse: collapse; font-size: 0.85em; margin-bottom: 1em; }
table.results th, table.results td { border: 1px solid #bbb; padding: 2px 6px; text-align: right; }
table.results th { background: #eee; } table.results td.method { text-align: left; }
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


def _fmt(rec: pd.Series) -> str:
    text = f"{rec['mean']:.1f}"
    if int(rec.get("n_seeds", 1) or 1) > 1 and pd.notna(rec.get("std")):
        text += f" &plusmn; {rec['std']:.1f}"
    return text


def table_html(agg: pd.DataFrame, table_id: str, labels: Mapping[str, str] | None = None) -> str:
    """One paper table's cells of ``agg`` (:func:`reports.data.aggregate`) as an HTML table: a
    row per method (and variant), a column per task and demo count, the mean success in percent
    (&plusmn; the standard deviation over seeds where there are several)."""
    t = agg[agg["table"] == table_id]
    if t.empty:
        return ""
    cols = sorted(dict.fromkeys(zip(t["task"], t["demos"])), key=lambda c: (list(TASK_NAMES).index(c[0])
                                                                          if c[0] in TASK_NAMES else 99, c))
    rows = list(dict.fromkeys(zip(t["method"], t["variant"])))
    head = "".join(f"<th>{html.escape(TASK_NAMES.get(task, task))}<br>{int(d)} demos</th>" for task, d in cols)
    body = []
    for method, variant in rows:
        name = (labels or {}).get(method, method) + (f" ({variant})" if variant else "")
        cells = []
        for task, d in cols:
            sel = t[(t["method"] == method) & (t["variant"] == variant) & (t["task"] == task) & (t["demos"] == d)]
            cells.append(f"<td>{_fmt(sel.iloc[0])}</td>" if len(sel) else "<td>&ndash;</td>")
        body.append(f"<tr><td class=\"method\">{html.escape(name)}</td>{''.join(cells)}</tr>")
    return (f"<table class=\"results\" id=\"table-{html.escape(table_id)}\"><thead><tr><th>method</th>{head}"
            f"</tr></thead><tbody>{''.join(body)}</tbody></table>")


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
                title: str = "report", captions: Mapping[str, str] | None = None) -> list[Path]:
    """Writes ``index.html`` and ``gallery.html`` into ``out_dir``; ``figures``: name -> PNG
    (in ``out_dir``), ``videos``: :func:`reports.runfolder.load_videos` of the run folders, their
    paths relative to ``out_dir``."""
    out = Path(out_dir)
    parts = [f"<h1>{html.escape(title)}</h1>",
             "<p>" + " &middot; ".join(x for x in (
                 "<a href=\"#tables\">tables</a>", "<a href=\"#figures\">figures</a>",
                 "<a href=\"#videos\">videos</a>", "<a href=\"gallery.html\">gallery</a>",
                 "<a href=\"tables.pdf\">tables.pdf</a>" if (out / "tables.pdf").is_file() else "") if x) + "</p>",
             "<h2 id=\"tables\">Tables (test success, %)</h2>"]
    for tid in table_ids:
        t = table_html(agg, tid, labels)
        if t:
            parts.append(f"<h3>{html.escape(tid)}</h3>{t}")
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
