"""``python -m harness report``: rebuild the paper's tables from a run's results or the paper.

The harness CLI calls :func:`main` with the arguments after ``report``::

    report RUN_DIR [--out DIR] [--compare-paper] [--std | --ci] [--no-pdf] [--readme FILE]
    report RUN_DIR RUN_DIR ... --out DIR [--compare-paper] [--std | --ci] [--no-pdf]
    report --paper [--out DIR] [--compare-paper] [--std | --ci] [--no-pdf]

Several run folders make one report of them all (every table they feed, one ordering page);
a cell's seed must come from one of them.

Exit status 0 on success, 2 on bad input (one ``error: ...`` line on stderr, nothing written),
1 when pdflatex fails on the generated files.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

from .build import ReportBuildError, build_report
from .data import ReportInputError
from .published import load_paper, paper_hyperparameters, read_paper_yaml
from .results import load_runs, run_folders

PAPER_OUT_DIR = Path("reports_out") / "paper"


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line instead of usage + message
        raise _UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m harness report",
                description="Rebuild the VoxAct-B paper's tables (LaTeX, PDF, PNG) and figures.")
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="run folder holding results/results.parquet; several make one report (needs --out)")
    p.add_argument("--paper", action="store_true",
                   help="render the paper's published numbers (no RUN_DIR)")
    p.add_argument("--out", type=Path, default=None,
                   help=f"output folder (default: RUN_DIR/report for one run folder, or {PAPER_OUT_DIR} with --paper)")
    p.add_argument("--compare-paper", action="store_true",
                   help="show the paper's value and the difference beside each number")
    spread = p.add_mutually_exclusive_group()
    spread.add_argument("--std", action="store_true", help="show +- the standard deviation over seeds")
    spread.add_argument("--ci", action="store_true",
                        help="show +- half the bootstrap 95%% confidence interval over seeds")
    p.add_argument("--paper-yaml", type=Path, default=None,
                   help="published_results.yaml (default: the paper's, reports/paper/published_results.yaml)")
    p.add_argument("--no-pdf", action="store_true", help="write the .tex files only")
    p.add_argument("--readme", type=Path, default=None, metavar="FILE",
                   help="also replace RUN_DIR's generated results block in FILE (README.md, or "
                        "RUN_DIR/README.md: the run's own page) with the run's results as Markdown "
                        "(reports/markdown.py)")
    return p


def run_report(run_dir: Path | Sequence[Path] | None, *, paper: bool = False, out: Path | None = None,
               compare_paper: bool = False, std: bool = False, ci: bool = False,
               paper_yaml: Path | None = None, compile_latex: bool = True,
               hparams: Mapping[str, Mapping[str, Any]] | None = None,
               labels: Mapping[str, str] | None = None,
               hparam_fields: Mapping[str, Mapping[str, str]] | None = None,
               paper_configs: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """Load the input, then build the report; raises ReportInputError before writing anything.

    ``hparams`` (method -> paper config) adds the hyperparameter table; with ``paper`` it
    defaults to the YAML's ``hyperparameters`` section; for a run, ``hparam_fields`` (method ->
    {row key: configuration field}) reads the values its results ran with from their records.
    ``paper_configs`` (runner -> its paper profile's configuration) sets the paper profile's
    training steps beside each measured profile in the captions. ``labels`` (method -> label) names the
    rows; a run's own ``method_label`` column (the runners that made it) takes precedence.
    ``run_dir``: one run folder, or several for one report of them all (``out`` then required).
    """
    labels = dict(labels or {})
    checkpoints = None
    runs = run_folders(run_dir)
    if paper:
        if runs:
            raise ReportInputError("--paper renders the paper's numbers and takes no RUN_DIR "
                                   "(use RUN_DIR --compare-paper to set a run beside the paper)")
        df = load_paper(paper_yaml)
        if hparams is None:
            hparams = paper_hyperparameters(paper_yaml)
        out_dir = out or PAPER_OUT_DIR
    else:
        if not runs:
            raise ReportInputError("RUN_DIR is required (or --paper for the paper's numbers)")
        if len(runs) > 1 and out is None:
            raise ReportInputError(f"--out: {len(runs)} run folders make one report; name its folder")
        df, run_labels, checkpoints = load_runs(runs)
        labels.update(run_labels)
        out_dir = out or runs[0] / "report"
    paper_df = load_paper(paper_yaml) if compare_paper else None
    alpha = (read_paper_yaml(paper_yaml).get("implementation") or {}).get("alpha") if compare_paper else None
    return build_report(df, out_dir, paper_df=paper_df, std=std, ci=ci, compare_paper=compare_paper,
                        hparams=hparams, checkpoints=checkpoints, compile_latex=compile_latex, labels=labels,
                        run_dir=None if paper else runs, hparam_fields=hparam_fields, paper_configs=paper_configs,
                        predefined_alpha=alpha if isinstance(alpha, dict) else None)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv: Sequence[str] | None = None,
         hparams: Mapping[str, Mapping[str, Any]] | None = None,
         labels: Mapping[str, str] | None = None,
         hparam_fields: Mapping[str, Mapping[str, str]] | None = None,
         paper_configs: Mapping[str, Mapping[str, Any]] | None = None) -> int:
    """``hparams``: the baselines' paper configurations (method -> {row key: value}) from the code;
    the harness passes them so that the hyperparameter table is rendered, never retyped, with
    ``hparam_fields`` (method -> {row key: configuration field}) to read a run's values from its
    records. ``labels``: every method's report label (``Runner.label``); ``paper_configs``:
    every runner's paper profile configuration (the captions' "the paper profile: ..."); both
    passed by the harness too."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code) if isinstance(exc.code, int) else 0
    readme_text = None
    try:
        if args.readme is not None:      # checked before anything is written
            from .markdown import replace_block, results_markdown
            if args.paper or len(args.run_dirs) != 1:
                raise ReportInputError("--readme: needs one RUN_DIR (each run's results have a block of their own)")
            try:
                readme_text = replace_block(args.readme.read_text(), str(args.run_dirs[0]).rstrip("/"),
                                            results_markdown(args.run_dirs[0], labels, args.paper_yaml,
                                                             paper_configs=paper_configs),
                                            where=str(args.readme), readme=os.path.normpath(args.readme))
            except OSError as exc:
                raise ReportInputError(f"--readme: cannot read {args.readme} ({exc.strerror})") from None
        result = run_report(args.run_dirs or None, paper=args.paper, out=args.out,
                            compare_paper=args.compare_paper, std=args.std, ci=args.ci,
                            paper_yaml=args.paper_yaml, compile_latex=not args.no_pdf, hparams=hparams,
                            labels=labels, hparam_fields=hparam_fields, paper_configs=paper_configs)
    except ReportInputError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except ReportBuildError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 1

    out: Path = result["out_dir"]
    if readme_text is not None:
        from tasks.atomic import atomic_write
        atomic_write(str(args.readme), readme_text)
        print(f"readme: {args.readme}: the results block of {str(args.run_dirs[0]).rstrip('/')} regenerated")
    print(f"report: {out} ({len(result['tables'])} tables: {', '.join(result['tables'])})")
    print(f"  tables.tex: {out / 'tables.tex'}")
    if result["pdf"] is not None:
        pngs = [f for f in result["files"] if f.name.startswith("tables-p") and f.suffix == ".png"]
        print(f"  tables.pdf: {result['pdf']} ({result['pages']} pages"
              + (f", PNG per page: {out}/tables-p<N>.png" if pngs else "") + ")")
    elif args.no_pdf:
        print("  tables.pdf: not built (--no-pdf)")
    else:
        print("  tables.pdf: not built (pdflatex not found)")
    figures = [f for f in result["files"] if f.parent.name == "figures" and f.suffix == ".png"]
    for fig in figures:
        print(f"  figure: {fig}")
    if (out / "index.html") in result["files"]:
        print(f"  index.html: {out / 'index.html'} (tables, figures and videos; gallery.html beside it)")
    if result.get("ordering"):
        from .claims import verdict_summary
        print(f"  ordering.md: {out / 'ordering.md'} (the paper's orderings: {verdict_summary(result['ordering'])})")
    if result["unplaced"]:
        shown = "; ".join("/".join(str(v) for v in key) for key in result["unplaced"][:5])
        more = f" (+{len(result['unplaced']) - 5} more)" if len(result["unplaced"]) > 5 else ""
        print(f"note: {len(result['unplaced'])} result cells fit no table cell: {shown}{more}")
    for line in result.get("provenance_warnings", []):
        print(f"warning: {line} (marked \u00a7 in the tables)", file=sys.stderr)
    return 0

