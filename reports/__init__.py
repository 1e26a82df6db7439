"""Reports: the paper's tables and figures, rebuilt from a run's results or from the paper.

Usage (the harness CLI forwards ``report ...`` to :func:`reports.cli.main`)::

    python -m harness report --paper                 # the paper's numbers -> reports_out/paper/
    python -m harness report RUN_DIR --compare-paper --std   # a run -> RUN_DIR/report/
    python -m reports --paper --out /tmp/paper       # the same without the harness

What it writes (``reports.build``): one LaTeX fragment per table, named after the paper's
label (``sim-results.tex``, ``abl-results.tex``, ``multi-task-results.tex``,
``hparam_combined.tex``, ``ablation_act_diffusion.tex``, and the appendix-text results
``auto-alpha.tex``, ``new-appearances.tex``, ``single-camera.tex``); ``tables.tex``, a standalone
article with one table per page; ``tables.pdf`` and ``tables-p<N>.png`` when pdflatex / pdftoppm
are installed; figures under ``figures/`` (success vs demos, success vs alpha, checkpoint
search) when their data is present.

Data flow: both sources become one long-form frame (its columns: the module docstring of
``reports.data``): ``reports.published.load_paper`` reads ``reports/paper/published_results.yaml``,
the paper's numbers kept in the repository, and ``reports.results.load_results``
``RUN_DIR/results/results.parquet``, whose columns its module docstring specifies. ``aggregate``
(``reports.data``) reduces the frame to one row per cell (mean, std, bootstrap CI, seed count),
and ``reports.tables`` lays the cells out in the layouts of ``reports.layouts`` as in the paper:
booktabs rules, the best value per column in bold and the VoxAct-B row shaded where the paper
does so, "-" for a cell not run. The captions state what the cells stand on
(``reports.captions``, from the records, never the spec): the training seeds and test episodes
(a cell with another seed count shows its own as a subscript), each row's profile with its
training steps, and the stand-ins, a letter each with a legend naming what it replaces
(``reports.standins``). An upper bound (VoxPoser with scripted programs) keeps its row, in
italics, marked "(upper bound)", never bold. The reference methods (``expert``, ``noop``: the
bounds, not in the paper) are italic rows below the paper's rows and grey lines in the figures.
The hyperparameter table of a run (``reports.hparam_table``) sets the paper's values beside those
its results ran with.

LaTeX needs (Debian)::

    apt-get install -y --no-install-recommends texlive-latex-base texlive-latex-recommended poppler-utils
"""
import importlib

#: the package's names -> the module defining them, imported when a name is first read, so that
#: ``import reports`` (and the harness's ``import reports.schema``) loads no pandas or matplotlib
_LAZY = {"build_report": "build", "REPORT_SCHEMA_VERSION": "results", "ReportInputError": "data",
         "aggregate": "data", "load_paper": "published", "load_results": "results"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "REPORT_SCHEMA_VERSION", "ReportInputError", "aggregate", "build_report", "load_paper",
    "load_results",
]
