"""Write a report folder: one LaTeX fragment per table, a standalone ``tables.tex``, figures,
and (when ``pdflatex`` is installed) ``tables.pdf`` plus one PNG per page (``pdftoppm``).

Layout of ``out_dir``::

    <table id>.tex          fragment: a table environment (\\input it into any document)
    tables.tex              standalone article, one table per page (the ordering: a landscape long
                            table at 8 pt, over as many pages as it needs)
    tables.pdf, tables.log  compiled by pdflatex when it is on PATH
    tables-p<N>.png         page N at 80 dpi, when pdftoppm is on PATH
    figures/<name>.png|pdf  figures whose data is present
    index.html              with a run folder: the tables as HTML, every figure, every video
    gallery.html            per cell and task one success and one failure (first/last frame, video)

Every file is written under a temporary name and renamed into place.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from tasks.atomic import atomic_write

from .data import ReportInputError, aggregate, provenance_warnings
from .figures import (plot_checkpoint_curves, plot_failure_breakdown, plot_success_vs_alpha, plot_success_vs_demos,
                      plot_training_curves)
from .hparam_table import HPARAM_TABLE_ID, render_hparams, run_hyperparameters
from .latex import RenderedTable
from .options import choose_options
from .layouts import TABLE_SPECS, unplaced_cells, with_other_methods
from .published import load_paper
from .results import run_folders
from .tables import RenderOptions, render_table

# The order the tables come in the paper (the appendix-text ones where the text gives them).
TABLE_ORDER: tuple[str, ...] = (
    "sim-results", "abl-results", "multi-task-results", "auto-alpha", "new-appearances",
    "single-camera", HPARAM_TABLE_ID, "ablation_act_diffusion", "cross-sim",
    "checkpoint-selection", "tuned-vs-default", "learned-detector", "ordering",
)
FIGURE_NAMES: tuple[str, ...] = ("success_vs_demos", "success_vs_alpha", "checkpoint_curves", "training_curves",
                                 "failure_breakdown")
FIGURE_CAPTIONS: dict[str, str] = {
    "success_vs_demos": "test success against the number of demos",
    "success_vs_alpha": "test success against the crop fraction alpha",
    "checkpoint_curves": "validation success against the checkpoint step (the checkpoint search)",
    "training_curves": "training loss per method and task (dotted: translation error in voxels)",
    "failure_breakdown": "outcome of every test episode per cell (success or the failure cause)",
}
PREAMBLE = r"""\documentclass{article}
\usepackage[margin=2cm]{geometry}
\usepackage[table]{xcolor}
\usepackage{booktabs,array,colortbl,graphicx,amssymb,longtable,pdflscape}
\definecolor{lightgreen}{rgb}{0.8, 1.0, 0.8}
"""
PNG_DPI = 80


class ReportBuildError(RuntimeError):
    """pdflatex or pdftoppm failed on generated files (a bug, not bad input)."""


def write_atomic(path: Path, text: str) -> Path:
    atomic_write(path, text)
    return path


def standalone_document(table_ids: list[str]) -> str:
    body = [rf"\input{{{tid}}}" + "\n" + r"\clearpage" for tid in table_ids]
    return PREAMBLE + "\\begin{document}\n" + "\n".join(body) + "\n\\end{document}\n"


def _latex_error(log: str, stdout: str) -> str:
    for text in (log, stdout):
        for line in text.splitlines():
            if line.startswith("!"):
                return line[1:].strip()
    return "no error line in the log"


def compile_pdf(out: Path, *, timeout_s: float = 120.0) -> tuple[list[Path], int] | None:
    """Compile ``out/tables.tex``; returns (files written, page count), None without pdflatex."""
    pdflatex = shutil.which("pdflatex")
    if pdflatex is None:
        return None
    out = Path(out).resolve()      # pdflatex runs inside ``out``: a relative output dir would nest
    written: list[Path] = []
    with tempfile.TemporaryDirectory(dir=out, prefix=".latex-") as tmp_name:
        tmp = Path(tmp_name)
        cmd = [pdflatex, "-interaction=nonstopmode", "-halt-on-error", "-no-shell-escape",
               f"-output-directory={tmp}", "tables.tex"]
        try:
            proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True, errors="replace",
                                  timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)
        except subprocess.TimeoutExpired as exc:
            raise ReportBuildError(
                f"pdflatex timed out after {timeout_s:.0f} s on {out / 'tables.tex'}") from exc
        log_path = tmp / "tables.log"
        log = log_path.read_text(errors="replace") if log_path.is_file() else ""
        pdf = tmp / "tables.pdf"
        if proc.returncode != 0 or not pdf.is_file():
            if log_path.is_file():
                os.replace(log_path, out / "tables.log")
            raise ReportBuildError(
                f"pdflatex failed on {out / 'tables.tex'}: {_latex_error(log, proc.stdout)}")
        match = re.search(r"Output written on .*?\((\d+) pages?", log.replace("\n", ""))
        pages = int(match.group(1)) if match else 0
        for name in ("tables.pdf", "tables.log"):
            os.replace(tmp / name, out / name)
            written.append(out / name)
        written += _render_pages(out / "tables.pdf", out, tmp)
    return written, pages


def _render_pages(pdf: Path, out: Path, tmp: Path) -> list[Path]:
    pdftoppm = shutil.which("pdftoppm")
    if pdftoppm is None:
        return []
    proc = subprocess.run([pdftoppm, "-png", "-r", str(PNG_DPI), str(pdf), str(tmp / "page")],
                          capture_output=True, text=True, errors="replace", timeout=120,
                          stdin=subprocess.DEVNULL, check=False)
    if proc.returncode != 0:
        raise ReportBuildError(f"pdftoppm failed on {pdf}: {proc.stderr.strip().splitlines()[:1]}")
    pages = sorted(tmp.glob("page-*.png"), key=lambda p: int(p.stem.rsplit("-", 1)[1]))
    for old in out.glob("tables-p*.png"):
        old.unlink()
    written = []
    for i, png in enumerate(pages, start=1):
        final = out / f"tables-p{i}.png"
        os.replace(png, final)
        written.append(final)
    return written


def build_report(
    df: pd.DataFrame,
    out_dir: Path | str,
    *,
    paper_df: pd.DataFrame | None = None,
    std: bool = False,
    ci: bool = False,
    compare_paper: bool = False,
    hparams: Mapping[str, Mapping[str, Any]] | None = None,
    checkpoints: pd.DataFrame | None = None,
    compile_latex: bool = True,
    latex_timeout_s: float = 120.0,
    labels: Mapping[str, str] | None = None,
    run_dir: Path | str | Sequence[Path | str] | None = None,
    paper_configs: Mapping[str, Mapping[str, Any]] | None = None,
    hparam_fields: Mapping[str, Mapping[str, str]] | None = None,
    predefined_alpha: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Render every table that has data in ``df`` (the long-form frame of :mod:`reports.data`).

    ``paper_df`` (default: :func:`reports.published.load_paper`) feeds ``compare_paper``; ``hparams``
    (method -> config) adds the ``hparam_combined`` table; ``checkpoints`` the checkpoint-search
    figure; ``labels`` (method -> label: the runners' ``label``, and a run's ``method_label``
    column) names the rows and curves. A method with results that a paper table does not name
    gets a row of its own below the paper's, marked "not in the paper". For a run's results the
    hyperparameter table sets the paper's values (``hparams``) beside the ones the results ran
    with, read from their records' configurations through ``hparam_fields`` (method -> {row key:
    configuration field}); ``paper_configs`` (runner -> its paper profile's configuration) puts
    the paper profile's training steps beside each row's profile in the captions. Returns ``{"out_dir", "files", "tables", "pages", "pdf", "unplaced"}``: ``pages`` is
    the PDF's page count (None when pdflatex is absent or ``compile_latex`` is False) and
    ``unplaced`` the cells of ``df`` no table has a place for. ``run_dir`` (the run folder the
    results come from, or several) adds the ordering's evidence, the training curves, the failure
    breakdown and the pages ``index.html`` / ``gallery.html`` with the runs' evaluation videos
    (reports/html.py). With ``compare_paper`` the pages and the success figures set the paper's
    values beside the run's (``predefined_alpha``, task -> the paper's alpha, places its
    predefined-alpha value on the alpha axis).
    """
    runs = run_folders(run_dir)
    if std and ci:
        raise ValueError("std and ci are exclusive")
    options = RenderOptions(spread="std" if std else "ci" if ci else "none", compare_paper=compare_paper)
    agg = choose_options(aggregate(df), TABLE_SPECS, labels)   # tuned entries fill their method's row where better on validation
    published = bool(len(df)) and bool(df["seed"].isna().all())
    paper_agg = None
    if compare_paper:
        paper_agg = aggregate(paper_df if paper_df is not None else load_paper())

    rendered: dict[str, RenderedTable] = {}
    present = set(agg["table"]) if len(agg) else set()
    specs = {table_id: with_other_methods(spec, agg, labels) for table_id, spec in TABLE_SPECS.items()}
    for table_id, spec in specs.items():
        if table_id in present:
            rendered[table_id] = render_table(spec, agg, paper_agg=paper_agg, options=options,
                                              published=published, labels=labels, paper_configs=paper_configs)
    if hparams and published:           # the paper's table
        rendered[HPARAM_TABLE_ID] = render_hparams(hparams)
    elif hparams:                       # the paper's values beside the ones the results ran with
        got = run_hyperparameters(agg, hparams, hparam_fields or {}, labels)
        if got is not None:
            rendered[HPARAM_TABLE_ID] = render_hparams(got[0], caption=got[1])
    ordering = None
    if compare_paper and not published and rendered:     # the paper's orderings checked on the run
        from .claims import CLAIMS_ID, claims, cell_evidence, render_claims_markdown, render_claims_tex
        ordering = claims(agg, paper_agg, cell_evidence(runs), labels)
        if ordering:
            rendered[CLAIMS_ID] = RenderedTable(CLAIMS_ID, render_claims_tex(ordering),
                                                sum(c.kind == "claim" and c.verdict != "not measured" for c in ordering),
                                                sum(c.kind == "claim" for c in ordering))
    if not rendered:
        tables = ", ".join(sorted(present)) or "none"
        raise ReportInputError(f"no data for any paper table (tables in the input: {tables})")
    table_ids = [t for t in TABLE_ORDER if t in rendered]

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for table_id in TABLE_ORDER:
        path = out / f"{table_id}.tex"
        if table_id in rendered:
            files.append(write_atomic(path, rendered[table_id].tex))
        elif path.is_file():  # a stale fragment of an earlier build
            path.unlink()
    files.append(write_atomic(out / "tables.tex", standalone_document(table_ids)))
    if ordering:
        files.append(write_atomic(out / "ordering.md", render_claims_markdown(ordering) + "\n"))
    else:
        (out / "ordering.md").unlink(missing_ok=True)

    fig_dir = out / "figures"
    made: dict[str, list[Path]] = {
        "success_vs_demos": plot_success_vs_demos(agg, fig_dir / "success_vs_demos", labels=labels,
                                                  paper_agg=None if published else paper_agg),
        "success_vs_alpha": plot_success_vs_alpha(agg, fig_dir / "success_vs_alpha", labels=labels,
                                                  paper_agg=None if published else paper_agg,
                                                  predefined_alpha=predefined_alpha),
        "checkpoint_curves": (plot_checkpoint_curves(checkpoints, fig_dir / "checkpoint_curves")
                              if checkpoints is not None else []),
    }
    videos: list[dict] = []
    if runs:
        from .runfolder import load_failures, load_training_logs, load_videos

        def joined(load) -> pd.DataFrame:   # a cell two folders share (identical records) counts once
            return pd.concat([load(r) for r in runs], ignore_index=True).drop_duplicates(ignore_index=True)
        made["training_curves"] = plot_training_curves(joined(load_training_logs), fig_dir / "training_curves",
                                                       labels=labels)
        made["failure_breakdown"] = plot_failure_breakdown(joined(load_failures), fig_dir / "failure_breakdown")
        videos = [v for r in runs for v in load_videos(r, relative_to=out)]
    else:
        made.update(training_curves=[], failure_breakdown=[])
    for name, paths in made.items():
        files += paths
        if not paths:
            for ext in ("png", "pdf"):
                (fig_dir / f"{name}.{ext}").unlink(missing_ok=True)

    pages: int | None = None
    pdf: Path | None = None
    if compile_latex:
        result = compile_pdf(out, timeout_s=latex_timeout_s)
        if result is not None:
            compiled, pages = result
            files += compiled
            pdf = out / "tables.pdf"
    if runs:
        from .html import run_title, write_pages
        pngs = {n: p for n in FIGURE_NAMES for p in made.get(n, []) if p.suffix == ".png"}
        files += write_pages(out, agg=agg, table_ids=[t for t in table_ids if t != HPARAM_TABLE_ID],
                             figures=pngs, videos=videos, labels=labels, title=run_title(runs),
                             captions=FIGURE_CAPTIONS, paper_agg=paper_agg, paper_configs=paper_configs)
    return {
        "out_dir": out,
        "files": files,
        "tables": table_ids,
        "pages": pages,
        "pdf": pdf,
        "unplaced": unplaced_cells(agg, specs),
        "ordering": ordering or [],
        "provenance_warnings": provenance_warnings(agg),
    }
