"""Tests of the reports package: the paper's tables rebuilt exactly, the results-store path,
bad input, the display options, and the figures."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from matplotlib.container import ErrorbarContainer

from harness.sweep.plan import build_plan
from harness.sweep.load import validate_doc
from harness.sweep.store import Store
from reports.build import TABLE_ORDER, build_report
from harness.hparams import method_labels
from reports.cli import main as report_main
from reports.data import ReportInputError, aggregate
from reports.figures import (
    checkpoint_curves_figure,
    plot_checkpoint_curves,
    plot_success_vs_alpha,
    plot_success_vs_demos,
    success_vs_demos_figure,
)
from reports.published import (
    default_paper_path,
    default_paper_tables_path,
    load_paper,
    paper_hyperparameters,
    read_paper_yaml,
)
from reports.results import REPORT_SCHEMA_VERSION, load_checkpoints, load_results

PAPER_TABLES = ("sim-results", "abl-results", "multi-task-results", "hparam_combined",
                "ablation_act_diffusion")
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
# the tables the paper report renders: all but our own (across simulators, selection's worth, the orderings)
PUBLISHED_TABLES = tuple(t for t in TABLE_ORDER if t not in ("cross-sim", "checkpoint-selection", "tuned-vs-default",
                                                                       "learned-detector", "ordering"))

LABELS = method_labels()     # what `python -m harness report` passes: every runner's label


def main(argv: list[str]) -> int:
    return report_main(argv, labels=LABELS)


# ----------------------------------------------------------------------------- LaTeX parsing

def _unwrap(text: str) -> str:
    text = text.replace(r"\method", "VoxAct-B").replace(r"\xspace", "")
    text = re.sub(r"\\rowcolor\{[^{}]*\}", "", text)
    text = re.sub(r"\$\^\{[^{}]*\}\$", "", text)          # footnote markers
    text = re.sub(r"\$(?:\^\{[^{}]*\})?_\{\\mathrm\{[^{}]*\}\}\$", "", text)   # and a cell's own seed count
    prev = None
    while prev != text:
        prev = text
        text = re.sub(r"\\(?:rebut|textbf)\{([^{}]*)\}", r"\1", text)
        text = re.sub(r"\\multicolumn\{\d+\}\{[^{}]*\}\{([^{}]*)\}", r"\1", text)
    return " ".join(text.split())


def _tabular(tex: str) -> str:
    """The first tabular of ``tex``, up to its own end (a cell may hold a tabular of its own)."""
    start = tex.index(r"\begin{tabular}")
    depth, at = 0, start
    for m in re.finditer(r"\\(begin|end)\{tabular\}", tex[start:]):
        depth += 1 if m.group(1) == "begin" else -1
        if depth == 0:
            at = start + m.start()
            break
    return tex[start:at]


def _parse(tabular: str) -> dict[str, Any]:
    """Header lines, body rows (raw and plain cells), rules of a tabular."""
    body_start = tabular.index(r"\midrule")
    body_end = tabular.index(r"\bottomrule")
    head = tabular[tabular.index(r"\toprule") + len(r"\toprule"):body_start]
    cmidrules = re.findall(r"\\cmidrule\(lr\)\{(\d+-\d+)\}", head)
    head = re.sub(r"\\cmidrule\(lr\)\{\d+-\d+\}", "", head)
    spans = [int(n) for n in re.findall(r"\\multicolumn\{(\d+)\}", head)]

    def rows(part: str) -> list[list[str]]:
        out = []
        for line in part.split(r"\\"):
            if line.strip():
                cells = [c.strip() for c in line.split("&")]
                while len(cells) > 1 and not _unwrap(cells[-1]):
                    cells.pop()
                out.append(cells)
        return out

    raw_body = rows(tabular[body_start + len(r"\midrule"):body_end])
    return {
        "header": [[_unwrap(c) for c in r] for r in rows(head)],
        "spans": spans,
        "cmidrules": cmidrules,
        "raw": raw_body,
        "body": [[_unwrap(c) for c in r] for r in raw_body],
        "bold": [[r"\textbf" in c for c in r] for r in raw_body],
        "shaded": [r"\rowcolor" in r[0] for r in raw_body],
    }


def _number(cell: str) -> float | None:
    if cell.strip() == "-":
        return None
    match = re.match(r"\s*(-?[0-9.]+(?:e-?[0-9]+)?)", cell)
    assert match, f"no number in cell {cell!r}"
    return float(match.group(1))


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def paper_doc() -> dict[str, Any]:
    return read_paper_yaml()


@pytest.fixture(scope="module")
def paper_report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    """``--paper`` rendered once (compiled when pdflatex is there)."""
    out = tmp_path_factory.mktemp("paper") / "report"
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["--paper", "--out", str(out)])
    return out, rc, buf.getvalue()


def _expected_from_yaml(doc: dict[str, Any]) -> dict[str, list[list[float | None]]]:
    """The numbers of each table, walked straight from the YAML in the paper's order."""
    sim, abl, multi, actdp = doc["sim_results"], doc["ablations"], doc["multi_task"], doc["act_dp_ablation"]
    app = doc["appendix_experiments"]
    multi_tasks = list(next(iter(multi["rows"].values())))
    actdp_tasks = list(next(iter(actdp["rows"].values())))
    new = app["new_appearances"]
    return {
        "sim-results": [[v for t in sim["tasks"] for v in r[t]] for r in sim["rows"].values()],
        "abl-results": [[v] for v in abl["rows"].values()],
        "multi-task-results": [[r[t] for t in multi_tasks] for r in multi["rows"].values()],
        "ablation_act_diffusion": [[v for t in actdp_tasks for v in r[t]] for r in actdp["rows"].values()],
        "auto-alpha": [[app["auto_alpha"]["estimated_alpha"]], [app["auto_alpha"]["predefined_alpha"]]],
        "new-appearances": [[new[t][m] for t in ("open_jar", "open_drawer")] for m in ("act", "voxact_b")],
        "single-camera": [[app["single_camera"]["front_only"]], [app["single_camera"]["front_and_wrists"]]],
    }


def _synthetic_results() -> pd.DataFrame:
    """A few cells of a run: full, missing, short of seeds, stand-in detector, plus noise rows."""
    rows = []

    def add(table: str, method: str, task: str, demos: int, variant: str, successes: list[float],
            *, asked: int = 3, detector: str = "owlvit_sam", split: str = "test") -> None:
        for seed, s in enumerate(successes):
            rows.append(dict(schema_version=REPORT_SCHEMA_VERSION, table=table, method=method,
                             task=task, demos=demos, variant=variant, seed=seed, success=s,
                             detector=detector, n_seeds_asked=asked, split=split))

    add("sim-results", "voxact_b", "open_jar", 10, "", [40.0, 44.0, 36.0])
    add("sim-results", "act", "open_jar", 10, "", [4.0, 8.0], detector="")          # 2 of 3 seeds
    add("sim-results", "voxact_b", "open_drawer", 10, "", [68.0, 72.0, 76.0], detector="sim_mask")
    add("sim-results", "voxact_b", "open_jar", 10, "", [100.0, 100.0, 100.0], split="val")  # ignored
    add("sim-results", "voxact_b_typo", "open_jar", 10, "", [1.0])                  # fits no cell
    return pd.DataFrame(rows)


def _write_run(run_dir: Path, df: pd.DataFrame) -> Path:
    (run_dir / "results").mkdir(parents=True)
    df.to_parquet(run_dir / "results" / "results.parquet")
    return run_dir


# ----------------------------------------------------------------------------- (1) paper tables

@pytest.mark.integration
def test_paper_mode_reproduces_the_paper_tables(paper_report: tuple[Path, int, str]) -> None:
    """Each of the paper's Tables 1-5 as its LaTeX source lays it out (reports/paper/published_tables.yaml:
    header lines, spans, rules, rows, the bold cells and the shaded rows)."""
    out, rc, _ = paper_report
    assert rc == 0
    import yaml
    layouts = yaml.safe_load(default_paper_tables_path().read_text())
    assert sorted(layouts) == sorted(PAPER_TABLES)
    for label in PAPER_TABLES:
        ours = _parse(_tabular((out / f"{label}.tex").read_text()))
        paper = layouts[label]
        assert ours["header"] == paper["header"], label
        assert ours["spans"] == paper["spans"], label
        assert ours["cmidrules"] == paper["cmidrules"], label
        assert ours["body"] == paper["body"], label          # row labels, order and numbers
        assert [[i, j] for i, row in enumerate(ours["bold"]) for j, b in enumerate(row) if b] == paper["bold"], label
        assert [i for i, s in enumerate(ours["shaded"]) if s] == paper["shaded"], label


@pytest.mark.integration
def test_paper_mode_numbers_match_the_yaml(paper_report: tuple[Path, int, str],
                                           paper_doc: dict[str, Any]) -> None:
    out = paper_report[0]
    for label, expected in _expected_from_yaml(paper_doc).items():
        body = _parse(_tabular((out / f"{label}.tex").read_text()))["body"]
        got = [[_number(c) for c in row[1:]] for row in body]
        assert got == expected, label
    hp = paper_doc["hyperparameters"]
    body = _parse(_tabular((out / "hparam_combined.tex").read_text()))["body"]
    methods = list(hp)
    cells = {(row[0], m): _number(row[1 + i]) for row in body for i, m in enumerate(methods)}
    n_values = sum(len(cfg) for cfg in hp.values())
    assert sum(v is not None for v in cells.values()) == n_values
    for m, cfg in hp.items():
        assert sorted(v for (_, mm), v in cells.items() if mm == m and v is not None) == sorted(
            float(v) for v in cfg.values())


def test_load_paper_has_one_row_per_published_cell(paper_doc: dict[str, Any]) -> None:
    df = load_paper()
    expected = sum(v is not None for rows in _expected_from_yaml(paper_doc).values()
                   for row in rows for v in row)
    assert len(df) == expected
    assert df["seed"].isna().all() and (df["n_seeds"] >= 3).all()
    assert not df.duplicated(["table", "method", "task", "demos", "variant"]).any()


# ----------------------------------------------------------------------------- (2) compiles

@pytest.mark.integration
def test_latex_compiles_with_expected_pages(paper_report: tuple[Path, int, str]) -> None:
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is not installed (CI is set): apt-get install texlive-latex-base "
                        "texlive-latex-recommended poppler-utils")
        pytest.skip("pdflatex not installed")
    out, rc, stdout = paper_report
    assert rc == 0
    assert (out / "tables.pdf").is_file()
    assert f"({len(PUBLISHED_TABLES)} pages" in stdout
    if shutil.which("pdftoppm") is None and IN_CI:
        pytest.fail("pdftoppm is not installed (CI is set): apt-get install poppler-utils")
    if shutil.which("pdftoppm") is not None:
        assert sorted(p.name for p in out.glob("tables-p*.png")) == sorted(
            f"tables-p{i}.png" for i in range(1, len(PUBLISHED_TABLES) + 1))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no temp files left
    assert (out / "figures" / "success_vs_demos.png").is_file()


# ----------------------------------------------------------------------------- (3) results store

def test_results_store_renders_dashes_and_markers(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run", _synthetic_results())
    df = load_results(run)
    assert set(df["method"]) == {"voxact_b", "act", "voxact_b_typo"}
    result = build_report(df, tmp_path / "out", compile_latex=False, labels=LABELS)
    assert result["tables"] == ["sim-results"]
    assert result["unplaced"] == [("sim-results", "voxact_b_typo", "open_jar", 10, "")]
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    parsed = _parse(_tabular(tex))
    labels = [r[0] for r in parsed["body"]]
    grid = {lab: row[1:] for lab, row in zip(labels, parsed["raw"], strict=True)}
    plain = {lab: row[1:] for lab, row in zip(labels, parsed["body"], strict=True)}
    assert plain["Diffusion Policy"] == ["-"] * 8
    assert plain["VoxAct-B (ours)"] == ["40.0", "-", "72.0", "-", "-", "-", "-", "-"]  # val rows ignored
    assert plain["ACT w/Transformers"][0] == "6.0"
    # 2 of the 3 seeds the sweep asked for: the cell says so, the caption states what most cells have
    assert grid["ACT w/Transformers"][0] == r"6.0$_{\mathrm{2\ seeds}}$"
    assert "mean over 3 training seeds; a cell with another count shows its own as a subscript (2-3 seeds in all)" in tex
    assert "the sweep asked for 3 seeds a cell" in tex and "reproduced by this benchmark" in tex
    # the stand-in detector on one VoxAct-B cell, named by what it replaces; the learned word
    # embedding on every VoxAct-B cell, on its row's label
    raw_labels = [r[0] for r in parsed["raw"]]
    assert r"\rowcolor{lightgreen} VoxAct-B (ours)$^{b}$" in raw_labels and "ACT w/Transformers$^{c}$" in raw_labels
    assert grid["VoxAct-B (ours)"][2] == r"\textbf{72.0}$^{a}$" and grid["VoxAct-B (ours)"][0] == r"\textbf{40.0}"
    assert r"$^{a}$\,the renderer's instance mask in place of OWL-ViT + SAM" in tex
    assert r"$^{b}$\,a learned word embedding in place of CLIP RN50's text features" in tex
    assert parsed["bold"][labels.index("VoxAct-B (ours)")][1]          # [0] is the label


def test_a_method_that_trains_nothing_is_one_evaluation_not_a_mean_over_seeds(tmp_path: Path) -> None:
    """VoxPoser has no training seeds: its one evaluation neither shows a seed count of its own
    (also where an older run asked for 3) nor counts in the caption's seeds, and a note says so;
    it fills both demo columns, as in the paper."""
    df = _synthetic_results()
    base = df.iloc[0].to_dict()
    df["trains"] = True
    extra = [{**base, "method": "voxposer", "task": "open_drawer", "demos": 10, "seed": 0, "success": 32.0,
              "detector": "", "n_seeds_asked": 3, "trains": False, "split": "test", "table": "sim-results",
              "variant": ""}]
    df = pd.concat([df[df["method"] != "voxact_b_typo"], pd.DataFrame(extra)], ignore_index=True)
    run = _write_run(tmp_path / "run", df)
    build_report(load_results(run), tmp_path / "out", compile_latex=False, labels=LABELS)
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    parsed = _parse(_tabular(tex))
    labels = [r[0] for r in parsed["body"]]
    grid = {lab: row[1:] for lab, row in zip(labels, parsed["raw"], strict=True)}
    plain = {lab: row[1:] for lab, row in zip(labels, parsed["body"], strict=True)}
    assert plain["VoxPoser"][2:4] == ["32.0", "32.0"]             # open_drawer, 10 and 100 demos
    assert "$" not in grid["VoxPoser"][2]                          # no seed count of its own
    assert r"\mathrm{2\ seeds}" in grid["ACT w/Transformers"][0]   # a trained method's 2 of 3 still is
    assert "mean over 3 training seeds" in tex
    assert "VoxPoser trains nothing: one evaluation on the test episodes, not a mean over training seeds" in tex


@pytest.mark.integration
def test_results_report_compiles_with_all_options(tmp_path: Path) -> None:
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is not installed (CI is set)")
        pytest.skip("pdflatex not installed")
    run = _write_run(tmp_path / "run", _synthetic_results())
    assert main([str(run), "--compare-paper", "--ci"]) == 0
    assert (run / "report" / "tables.pdf").is_file()


# ----------------------------------------------------------------------------- (4) bad input

def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("error: ")
    return err


@pytest.mark.parametrize("case", ["no_run_dir", "missing_dir", "empty_dir", "old_schema",
                                  "missing_columns", "only_val", "paper_and_run", "std_and_ci",
                                  "not_parquet", "no_table", "bad_success", "no_seed"])
def test_bad_input_exits_2_with_one_line(case: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    out = tmp_path / "out"
    good = _synthetic_results()
    argv = [str(run), "--out", str(out)]
    if case == "no_run_dir":
        argv = ["--out", str(out)]
    elif case == "empty_dir":
        run.mkdir()
    elif case == "old_schema":
        _write_run(run, good.assign(schema_version=0))
    elif case == "missing_columns":
        _write_run(run, good.drop(columns=["detector", "n_seeds_asked"]))
    elif case == "only_val":
        _write_run(run, good.assign(split="val"))
    elif case == "paper_and_run":
        run.mkdir()
        argv = ["--paper", *argv]
    elif case == "std_and_ci":
        _write_run(run, good)
        argv += ["--std", "--ci"]
    elif case == "not_parquet":
        (run / "results").mkdir(parents=True)
        (run / "results" / "results.parquet").write_text("not parquet\n")
    elif case == "no_table":
        _write_run(run, good.assign(table="real-world"))
    elif case == "bad_success":
        _write_run(run, good.assign(success=good["success"] + 50.0))
    elif case == "no_seed":
        _write_run(run, good.assign(seed=None))
    assert main(argv) == 2
    err = _one_error_line(capsys)
    if case == "old_schema":
        assert "schema_version 0" in err
    if case == "missing_columns":
        assert "detector, n_seeds_asked" in err
    assert not out.exists()


def test_load_results_raises_report_input_error(tmp_path: Path) -> None:
    with pytest.raises(ReportInputError, match="no results in"):
        load_results(tmp_path)


# ----------------------------------------------------------------------------- (5) options

def test_std_ci_and_compare_paper_in_output(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run", _synthetic_results())
    std = np.std([40.0, 44.0, 36.0], ddof=1)
    assert main([str(run), "--std", "--no-pdf", "--out", str(tmp_path / "std")]) == 0
    tex = (tmp_path / "std" / "sim-results.tex").read_text()
    assert rf"\textbf{{40.0}} $\pm$ {std:.1f}" in tex and "standard deviation" in tex

    assert main([str(run), "--ci", "--no-pdf", "--out", str(tmp_path / "ci")]) == 0
    tex = (tmp_path / "ci" / "sim-results.tex").read_text()
    agg = aggregate(load_results(run))
    cell = agg[(agg["method"] == "voxact_b") & (agg["task"] == "open_jar")].iloc[0]
    lo, hi = float(cell["ci_lo"]), float(cell["ci_hi"])
    assert lo < 40.0 < hi
    assert rf"\textbf{{40.0}} $\pm$ {(hi - lo) / 2:.1f}" in tex and "bootstrap 95" in tex

    assert main([str(run), "--compare-paper", "--no-pdf", "--out", str(tmp_path / "cmp")]) == 0
    tex = (tmp_path / "cmp" / "sim-results.tex").read_text()
    paper = load_paper().set_index(["table", "method", "task", "demos", "variant"])["success"]
    p = paper[("sim-results", "voxact_b", "open_jar", 10, "")]
    # the paper's value below ours (a cell's two lines), so that the table keeps its width
    stack = r"\begin{tabular}[t]{@{}c@{}}%s\\%s\end{tabular}"
    assert stack % (r"\textbf{40.0}", rf"{{\scriptsize({p:.1f}, ${40.0 - p:+.1f}$)}}") in tex
    p100 = paper[("sim-results", "voxact_b", "open_jar", 100, "")]
    assert stack % ("-", rf"{{\scriptsize({p100:.1f})}}") in tex          # not run, paper's value
    assert stack % ("-", r"{\scriptsize(-)}") in tex                       # PerActs 100: neither
    assert "below a number: the paper's value and the difference" in tex


def test_aggregate_is_deterministic_and_order_free() -> None:
    df = _synthetic_results()
    df = df[df["split"] == "test"]
    a = aggregate(df)
    b = aggregate(df.sample(frac=1.0, random_state=3))
    key = ["table", "method", "task", "demos", "variant"]
    pd.testing.assert_frame_equal(a.sort_values(key).reset_index(drop=True),
                                  b.sort_values(key).reset_index(drop=True))
    row = a[(a["method"] == "act")].iloc[0]
    assert (row["n_seeds"], row["n_seeds_asked"], row["mean"]) == (2, 3, 6.0)


def test_hparam_table_takes_a_caller_mapping(tmp_path: Path) -> None:
    hp = {"voxact_b": {"learning_rate": 5e-4, "voxels": 50}, **paper_hyperparameters()}
    result = build_report(load_paper(), tmp_path, hparams=hp, compile_latex=False, labels=LABELS)
    body = _parse(_tabular((tmp_path / "hparam_combined.tex").read_text()))["body"]
    rows = {r[0]: r[1:] for r in body}
    assert rows["learning rate"] == ["5e-4", "3e-5", "1e-4"]
    assert rows["voxels"] == ["50", "-", "-"]
    assert "hparam_combined" in result["tables"]


# ----------------------------------------------------------------------------- figures

def test_checkpoint_curves_figure(tmp_path: Path) -> None:
    steps = [10_000, 20_000, 30_000]
    ckpt = pd.DataFrame(
        [dict(cell=cell, policy=pol, checkpoint_step=s, success=v)
         for cell in ("voxact_b/open_drawer/10/seed0", "voxact_b/open_jar/10/seed0")
         for pol, vals in (("acting", [20.0, 48.0, 40.0]), ("stabilizing", [44.0, 52.0, 50.0]))
         for s, v in zip(steps, vals, strict=True)]
    )
    files = plot_checkpoint_curves(ckpt, tmp_path / "ckpt")
    assert [f.name for f in files] == ["ckpt.png", "ckpt.pdf"] and all(f.stat().st_size for f in files)
    assert plot_checkpoint_curves(ckpt.iloc[:0], tmp_path / "none") == []
    with pytest.raises(ValueError, match="policy"):
        plot_checkpoint_curves(ckpt.drop(columns=["policy"]), tmp_path / "bad")


def test_alpha_and_demos_figures_only_with_data(tmp_path: Path) -> None:
    rows = [dict(table="auto-alpha", method="voxact_b", task="open_drawer", demos=10,
                 variant=v, seed=s, success=x + s, detector="", n_seeds_asked=2)
            for v, x in (("alpha=0.3", 50.0), ("alpha=0.4", 70.0), ("alpha=0.5", 60.0),
                         ("auto_alpha", 30.0)) for s in range(2)]
    agg = aggregate(pd.DataFrame(rows))
    assert len(plot_success_vs_alpha(agg, tmp_path / "alpha")) == 2
    assert plot_success_vs_demos(agg, tmp_path / "demos") == []            # no sim-results
    assert plot_success_vs_alpha(aggregate(load_paper()), tmp_path / "a2") == []


def test_the_paper_s_numbers_are_in_the_repository() -> None:
    """The published numbers and the tables' layout are the package's own files, with their source."""
    root = Path(__file__).resolve().parents[1]
    for path, name in ((default_paper_path(), "published_results.yaml"),
                       (default_paper_tables_path(), "published_tables.yaml")):
        assert path.is_file() and path.resolve() == root / "reports" / "paper" / name
        head = path.read_text().split("\n\n", 1)[0]
        assert "arXiv:2407.04152" in head and "CoRL 2024" in head and "Tables 1-5" in head


@pytest.mark.integration
def test_pdf_compiles_into_a_relative_out_dir(tmp_path, monkeypatch):
    """pdflatex runs inside the output folder: a relative --out (as `make run` passes) must work."""
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is missing in CI")
        pytest.skip("pdflatex not installed")
    monkeypatch.chdir(tmp_path)
    assert main(["--paper", "--out", "rel/report"]) == 0
    assert (tmp_path / "rel" / "report" / "tables.pdf").is_file()


def test_the_provenance_mark_is_on_a_dirty_tree_or_two_code_versions_only(tmp_path: Path, capsys) -> None:
    """A cell whose stages ran at several commits (a resumed or merged sweep) is not marked; one
    with records from a dirty tree, or a component at two versions among its records or across
    the seeds it averages, is, and the warning and the table's footnote say what differs."""
    one = json.dumps({"demo schema": [4], "runner voxact_b": [2], "task open_jar": [3]})
    cases = (  # method, task, per seed: (commits, dirty stages, code versions)
        ("voxact_b", "open_jar", [("a" * 40 + "," + "b" * 40, "", one), ("c" * 40, "", one)]),     # not marked
        ("voxact_b", "open_drawer", [("a" * 40, "demos@aaaaaaa", json.dumps({"task open_drawer": [3]})),
                                     ("a" * 40, "", json.dumps({"task open_drawer": [3]}))]),
        ("act", "open_jar", [("a" * 40, "", json.dumps({"runner act": [1]})),
                             ("a" * 40, "", json.dumps({"runner act": [2]}))]),                    # across seeds
        ("act", "open_drawer", [("a" * 40, "", json.dumps({"task open_drawer": [2, 3]}))]),       # within a seed
    )
    rows = []
    for method, task, seeds in cases:
        for seed, (commits, dirty, versions) in enumerate(seeds):
            rows.append(dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=method, task=task,
                             demos=10, variant="", seed=seed, success=50.0, detector="", n_seeds_asked=len(seeds),
                             split="test", git_commit=commits[:40], git_commits=commits, git_dirty=bool(dirty),
                             git_dirty_stages=dirty, code_versions=versions))
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    assert main([str(run), "--no-pdf", "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    warn = sorted(ln for ln in err.splitlines() if ln.startswith("warning:"))
    assert warn == [
        "warning: sim-results/act/open_drawer/d10: task open_drawer at v2 and v3 (marked \u00a7 in the tables)",
        "warning: sim-results/act/open_jar/d10: runner act at v1 and v2 (marked \u00a7 in the tables)",
        "warning: sim-results/voxact_b/open_drawer/d10: records made from a tree with uncommitted changes "
        "(demos at aaaaaaa) (marked \u00a7 in the tables)"], err
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    parsed = _parse(_tabular(tex))
    labels = [r[0] for r in parsed["body"]]
    grid = {lab: row[1:] for lab, row in zip(labels, parsed["raw"], strict=True)}
    assert r"\S" not in grid["VoxAct-B (ours)"][0]                       # open_jar: 3 commits, one code
    assert r"\S" in grid["VoxAct-B (ours)"][2] and r"\S" in grid["ACT w/Transformers"][0]
    assert r"\S" in grid["ACT w/Transformers"][2]
    note = next(ln for ln in tex.splitlines() if ln.strip().startswith(r"$^{\S}$"))
    assert ("not traceable to one clean commit's code: records made from a tree with uncommitted changes "
            r"(demos at aaaaaaa); runner act at v1 and v2; task open\_drawer at v2 and v3." in note)


def test_the_store_writes_what_a_cell_s_records_were_made_from(tmp_path: Path) -> None:
    """Store.records_provenance over a cell's records: the commits, the dirty ones by stage, and
    each component's versions; rebuild() writes them as results.parquet's columns."""
    store = Store(str(tmp_path / "run"))
    os.makedirs(store.records_dir)
    recs = {"demos-x": {"stage": "demos", "git_commit": "a" * 40, "git_dirty": True,
                        "code_versions": {"tasks": {"open_drawer": 3}, "demo_schema": 4}},
            "train-x": {"stage": "train", "git_commit": "b" * 40, "git_dirty": False,
                        "code_versions": {"tasks": {"open_drawer": 3}, "runner": {"name": "act", "version": 1},
                                          "demo_schema": 4}},
            "test-x": {"stage": "test", "git_commit": "b" * 40, "git_dirty": False,
                       "code_versions": {"tasks": {"open_drawer": 2}, "runner": {"name": "act", "version": 1}}}}
    for sid, r in recs.items():
        (Path(store.records_dir) / f"{sid}.json").write_text(json.dumps({"id": sid, **r}))
    got = store.records_provenance(["demos-x", "train-x", "test-x", "missing-x"])
    assert got["git_commits"] == "a" * 40 + "," + "b" * 40 and got["git_dirty"] is True
    assert got["git_dirty_stages"] == "demos@aaaaaaa"
    assert json.loads(got["code_versions"]) == {"demo schema": [4], "runner act": [1], "task open_drawer": [2, 3]}
    assert store.records_provenance(["train-x"])["git_dirty_stages"] == ""
    from reports.schema import PROVENANCE_COLUMNS
    assert {"git_dirty_stages", "code_versions"} <= set(PROVENANCE_COLUMNS)


def test_results_without_provenance_columns_are_not_marked(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run", _synthetic_results())
    agg = aggregate(load_results(run))
    assert not agg["mixed_provenance"].any()


# ----------------------------------------------------------------------------- issue 19: every policy, the bounds

CKPT_STEPS = (10, 20, 30)
CKPT_METHODS = ("act", "bimanual_peracts", "voxact_b")   # one policy; left and right; acting and stabilizing
POLICIES = {"act": ["policy"], "bimanual_peracts": ["left", "right"], "voxact_b": ["acting", "stabilizing"]}


def _curve(cell_index: int, policy_index: int, *, flat: bool) -> list[float]:
    """Validation success (%) of one policy's checkpoints; ``flat``: all zero, as in a smoke run."""
    if flat:
        return [0.0] * len(CKPT_STEPS)
    base = [20.0, 60.0, 40.0] if policy_index == 0 else [30.0, 35.0, 50.0]
    return [v + 4.0 * cell_index for v in base]


def _search(cell, cell_index: int, flat: bool) -> tuple[list[dict], dict[str, int]]:
    """A selection's evaluations as harness/sweep/execute.py records them (one phase per policy; the
    others at the latest checkpoint, then at the chosen one) and the chosen steps: the best
    validation score, the latest checkpoint on ties."""
    curves = {p: dict(zip(CKPT_STEPS, _curve(cell_index, i, flat=flat), strict=True))
              for i, p in enumerate(cell.policies)}
    chosen = {p: CKPT_STEPS[-1] for p in cell.policies}
    evaluations: list[dict] = []
    for p in cell.policies:
        for step in CKPT_STEPS:
            cand = {**chosen, p: step}
            score = sum(curves[q][cand[q]] for q in cell.policies) / len(cell.policies) / 100.0
            evaluations.append({"candidate": {q: {"step": s} for q, s in cand.items()}, "score": score,
                                "phase": p, "records": [f"eval-{cell_index}-{p}-{step}"]})
        best = max((e for e in evaluations if e["phase"] == p),
                   key=lambda e: (round(e["score"], 9), e["candidate"][p]["step"]))
        chosen[p] = best["candidate"][p]["step"]
    return evaluations, chosen


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A run folder written by the harness's own store (Store.put, Store.rebuild) from a plan of
    a Table 1 sweep: ACT (one policy), Bimanual PerActs (left, right), VoxAct-B (acting,
    stabilizing), expert and noop, on two tasks and two seeds. The open_jar seed-1 cells'
    validation curves are flat zeros (as in the smoke run of `make run`)."""
    run = tmp_path_factory.mktemp("recorded") / "run"
    doc = {"name": "fig", "profile": "smoke", "output": str(run),
           "grid": {"tasks": ["open_drawer", "open_jar"], "demos": [10], "seeds": [0, 1],
                    "methods": [{"name": m} for m in (*CKPT_METHODS, "expert", "noop")]},
           "evaluation": {"val_episodes": 4, "test_episodes": 4}}
    plan = build_plan(validate_doc(doc))
    store = Store(str(run))
    os.makedirs(store.records_dir)
    chosen_steps: dict[str, dict[str, int]] = {}
    test_success = {"expert": [True] * 4, "noop": [False] * 4}
    for i, cell in enumerate(plan.runnable):
        candidate: dict[str, dict] = {}
        if cell.policies:
            flat = cell.tasks == ("open_jar",) and cell.seed == 1
            evaluations, chosen = _search(cell, i, flat)
            chosen_steps[cell.id] = chosen
            candidate = {p: {"policy": p, "step": s, "train": f"train-{i}", "path": f"ckpt/{p}_{s}"}
                         for p, s in chosen.items()}
            store.put(cell.select_stage.id, {
                "stage": "select", "cell": cell.id, "strategy": cell.strategy, "chosen": candidate,
                "checkpoints": {p: [{"policy": p, "step": s, "train": f"train-{i}", "path": f"ckpt/{p}_{s}"}
                                    for s in CKPT_STEPS] for p in cell.policies},
                "evaluations": evaluations, "evaluations_requested": len(evaluations), "wall_s": 1.0})
        for t in cell.test_stages:
            wins = test_success.get(cell.label, [True, False, False, (i % 2) == 0])
            store.put(t.id, {"stage": "test", "cell": cell.id, "split": "test", "task": t.task,
                                "checkpoints": candidate, "tags": {"detector": "sim_mask"}, "wall_s": 1.0,
                                "episodes": [{"seed": k, "success": w} for k, w in enumerate(wins)]})
    store.rebuild(plan)
    return {"run": run, "plan": plan, "chosen": chosen_steps}


def _policy_lines(ax: Any) -> list[Any]:
    return [ln for ln in ax.get_lines() if not ln.get_label().startswith("_") and ln.get_marker() != "*"]


def test_checkpoint_curves_draw_every_policy_with_the_chosen_checkpoint(recorded_run: dict[str, Any]) -> None:
    ckpt = load_checkpoints(recorded_run["run"])
    assert ckpt is not None and set(ckpt["policy"]) == {"policy", "left", "right", "acting", "stabilizing"}
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # "No artists with labels found to put in legend" was one
        fig = checkpoint_curves_figure(ckpt)
    assert fig is not None
    cells = [c for c in recorded_run["plan"].runnable if c.policies]
    assert [ax.get_title() for ax in fig.axes] == [c.id for c in cells]       # 12 panels, one per cell
    n_lines = 0
    for ax, cell in zip(fig.axes, cells, strict=True):
        lines = _policy_lines(ax)
        assert [ln.get_label() for ln in lines] == POLICIES[cell.label], cell.id
        for ln in lines:
            assert list(ln.get_xdata()) == list(CKPT_STEPS), cell.id
        n_lines += len(lines)
        # one star per policy, at the step the test used (the latest on the flat curves, where
        # the best validation score would have been the first)
        stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
        chosen = recorded_run["chosen"][cell.id]
        assert [list(s.get_xdata()) for s in stars] == [[chosen[p]] for p in POLICIES[cell.label]], cell.id
        assert ax.get_legend() is not None
    assert n_lines == 2 * 2 * (1 + 2 + 2)
    flat = next(ax for ax, c in zip(fig.axes, cells, strict=True) if c.id == "voxact_b/open_jar/d10/s1")
    assert [list(s.get_xdata()) for s in flat.get_lines() if s.get_marker() == "*"] == [[30], [30]]
    low, high = flat.get_ylim()
    assert low < 0.0 and high > 100.0               # the lines at 0 % clear of the frame


@pytest.mark.integration
def test_report_of_a_recorded_run_places_the_reference_rows(recorded_run: dict[str, Any], tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    compile_latex = shutil.which("pdflatex") is not None
    if not compile_latex and IN_CI:
        pytest.fail("pdflatex is not installed (CI is set)")
    argv = [str(recorded_run["run"]), "--compare-paper", "--out", str(out)] + ([] if compile_latex else ["--no-pdf"])
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    assert "fit no table cell" not in stdout                    # expert and noop have their rows
    assert (out / "figures" / "checkpoint_curves.png").stat().st_size > 0
    tex = (out / "sim-results.tex").read_text()
    tabular = _tabular(tex)
    body = tabular[tabular.index(r"\midrule") + len(r"\midrule"):tabular.index(r"\bottomrule")]
    paper_rows, reference_rows = body.split(r"\midrule")        # a rule between the paper's rows and the bounds
    assert r"\textit{Scripted expert (reference)}" in reference_rows and "VoxAct-B" in paper_rows
    rows = {_unwrap(r.split("&")[0]): [c.strip() for c in r.split("&")[1:]]
            for r in reference_rows.split(r"\\") if r.strip()}
    expert, noop = rows[r"\textit{Scripted expert (reference)}"], rows[r"\textit{No-op (reference)}"]
    # Open Jar 10, 100, Open Drawer 10, 100 (training-free: both demo columns), then not run
    assert [_number(_unwrap(c)) for c in expert] == [100.0] * 4 + [None] * 4
    assert [_number(_unwrap(c)) for c in noop] == [0.0] * 4 + [None] * 4
    assert not any(r"\textbf" in c or r"\scriptsize" in c for c in expert + noop)   # never bold, no paper value
    assert "references, not in the paper" in tex
    if compile_latex:
        assert (out / "tables.pdf").is_file()
        if shutil.which("pdftotext") is not None:
            text = subprocess.run(["pdftotext", "-layout", str(out / "tables.pdf"), "-"], capture_output=True,
                                  text=True, check=True).stdout
            assert "Scripted expert (reference)" in text and "No-op (reference)" in text


@pytest.mark.integration
def test_paper_tables_have_no_reference_rows(paper_report: tuple[Path, int, str]) -> None:
    out = paper_report[0]
    for label in PAPER_TABLES:
        assert "(reference)" not in (out / f"{label}.tex").read_text(), label


def test_success_vs_demos_keeps_equal_methods_apart_with_seed_error_bars() -> None:
    rows = []
    for method, per_seed in (("diffusion_policy", [0.0]), ("act", [0.0]), ("bimanual_peracts", [0.0]),
                             ("voxact_b", [0.0, 8.0, 4.0]), ("expert", [100.0]), ("noop", [0.0])):
        for demos in (10, 100):
            for seed, s in enumerate(per_seed):
                rows.append({"table": "sim-results", "method": method, "task": "open_drawer", "demos": demos,
                             "variant": "", "seed": seed, "success": s, "detector": "",
                             "n_seeds_asked": len(per_seed)})
    fig = success_vs_demos_figure(aggregate(pd.DataFrame(rows)), labels=LABELS)
    assert fig is not None
    ax, = fig.axes
    bars = {c.get_label(): c for c in ax.containers if isinstance(c, ErrorbarContainer)}
    learned = ["Diffusion Policy", "ACT w/Transformers", "Bimanual PerActs", "VoxAct-B (ours)"]
    assert sorted(bars) == sorted(learned)
    data_lines = {label: c.lines[0] for label, c in bars.items()}
    # four methods at 0 % with 10 demos: four distinct positions and four distinct markers
    xs = {label: float(ln.get_xdata()[0]) for label, ln in data_lines.items()}
    assert len(set(xs.values())) == 4 and all(8.0 < x < 12.5 for x in xs.values())
    assert len({ln.get_marker() for ln in data_lines.values()}) == 4
    # error bars where there are several seeds only
    assert bars["VoxAct-B (ours)"].has_yerr and not bars["ACT w/Transformers"].has_yerr
    # the bounds as horizontal reference lines, named as not in the paper, in the figure's legend
    refs = [ln for ln in ax.get_lines() if "reference, not in the paper" in ln.get_label()]
    assert sorted((ln.get_label(), tuple(ln.get_ydata())) for ln in refs) == [
        ("No-op (reference, not in the paper)", (0.0, 0.0)),
        ("Scripted expert (reference, not in the paper)", (100.0, 100.0))]
    legend_texts = [t.get_text() for lg in fig.legends for t in lg.get_texts()]
    assert set(learned) <= set(legend_texts) and len(legend_texts) == 6
    assert ax.get_ylim()[0] < 0.0


def test_cells_on_another_simulator_are_marked_and_never_mixed(tmp_path: Path) -> None:
    """A results row's ``sim`` reaches the table: a SAPIEN cell carries the simulator mark and a
    note naming it; one cell with rows of two simulators is refused with one line."""
    def row(method: str, seed: int, sim: str, success: float) -> dict:
        return dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=method, task="open_drawer",
                    demos=10, variant="", seed=seed, success=success, detector="", n_seeds_asked=1, split="test",
                    sim=sim)
    run = _write_run(tmp_path / "run", pd.DataFrame([row("act", 0, "sapien", 40.0), row("voxact_b", 0, "pybullet", 60.0)]))
    result = build_report(load_results(run), tmp_path / "out", compile_latex=False, labels=LABELS)
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    act = next(ln for ln in tex.splitlines() if ln.strip().startswith("ACT w/Transformers"))
    vox = next(ln for ln in tex.splitlines() if "VoxAct-B (ours)" in ln)
    assert r"\diamond" in act and r"\diamond" not in vox
    assert "ran on sapien; the other cells on PyBullet." in tex and result["tables"] == ["sim-results"]
    mixed = _write_run(tmp_path / "mixed", pd.DataFrame([row("act", 0, "sapien", 40.0), row("act", 1, "pybullet", 0.0)]))
    with pytest.raises(ReportInputError, match="mixes simulators pybullet, sapien"):
        build_report(load_results(mixed), tmp_path / "out2", compile_latex=False, labels=LABELS)


@pytest.mark.integration
def test_the_cross_simulator_table_puts_each_variant_in_its_train_to_test_column(tmp_path: Path) -> None:
    """sweeps/cross_sim.yaml's cells (variants pybullet, sapien, pybullet_to_sapien,
    sapien_to_pybullet) fill the cross-sim table's four columns in that order, unmarked (the
    columns name the simulators), and the PDF compiles with it."""
    import yaml
    spec = yaml.safe_load(open(os.path.join(os.path.dirname(__file__), "..", "sweeps", "cross_sim.yaml")))
    assert spec["table"] == "cross-sim"
    variants = [v["name"] for v in spec["grid"]["variations"]]
    test_sims = {v["name"]: v.get("test_sim", v["sim"]) for v in spec["grid"]["variations"]}
    values = {"act": [4.0, 8.0, 12.0, 16.0], "voxact_b": [20.0, 24.0, 28.0, 32.0]}
    rows = [dict(schema_version=REPORT_SCHEMA_VERSION, table="cross-sim", method=m, task="open_drawer", demos=10,
                 variant=v, seed=0, success=values[m][i], detector="", n_seeds_asked=1, split="test", sim=test_sims[v])
            for m in values for i, v in enumerate(variants)]
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    result = build_report(load_results(run), tmp_path / "out", compile_latex=shutil.which("pdflatex") is not None,
                          labels=LABELS)
    assert result["tables"] == ["cross-sim"] and not result["unplaced"]
    tex = (tmp_path / "out" / "cross-sim.tex").read_text()
    body = _parse(_tabular(tex))["body"]
    assert [[_number(c) for c in r[1:]] for r in body] == [values["act"], values["voxact_b"]]
    assert r"PB$\to$SA" in tex and r"\diamond" not in tex
    if shutil.which("pdflatex") is not None:
        assert result["pages"] == 1


def _pages_with_blocks(root: Path) -> list[Path]:
    """The Markdown pages that may hold generated results blocks: README.md, docs/*.md and the
    results folders' own pages."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md")), *sorted((root / "results").glob("*/README.md"))]


@pytest.mark.slow
def test_the_readme_results_blocks_are_generated_from_the_committed_results() -> None:
    """Every generated results block of every page (README.md, docs/, results/<run>/README.md) is
    what ``harness report RUN --readme PAGE`` writes from the committed results of RUN: a figure
    on a page cannot drift from its records."""
    from harness.hparams import paper_profiles
    from reports.markdown import blocks, replace_block, results_markdown
    root = Path(__file__).resolve().parents[1]
    configs = paper_profiles()          # what `python -m harness report` passes
    # README's summary is Table 1's block; each committed run's page carries its own block (a tune
    # folder has no results table to generate one from)
    assert [run for run, _ in blocks((root / "README.md").read_text())] == ["results/table1-cpu"]
    runs_committed = sorted(d for d in (root / "results").iterdir()
                            if (d / "plan.json").is_file() or (d / "records").is_dir())
    assert len(runs_committed) >= 12
    for d in runs_committed:
        assert (d / "README.md").is_file(), f"{d.name} has no page (results/{d.name}/README.md)"
        if (d / "results" / "results.parquet").is_file():
            assert f"results/{d.name}" in [run for run, _ in blocks((d / "README.md").read_text())], d.name
    stale = []
    for page in _pages_with_blocks(root):
        text = page.read_text()
        runs = [run for run, _ in blocks(text)]
        assert len(set(runs)) == len(runs), f"{page}: a run with two blocks"
        rel = page.relative_to(root).as_posix()
        regenerated = text
        for run in runs:
            regenerated = replace_block(regenerated, run, results_markdown(root / run, LABELS, paper_configs=configs),
                                        readme=rel)
        if regenerated != text:
            stale += [f"python -m harness report {run} --readme {rel}" for run in runs]
    if stale:
        raise AssertionError("generated results differ from the committed results; rerun " + "; ".join(stale))


@pytest.mark.integration
def test_readme_flag_refuses_a_file_without_the_run_s_markers(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# a readme with no results block\n")
    run = Path(__file__).resolve().parents[1] / "results" / "baselines_open_drawer"
    rc = main([str(run), "--readme", str(readme), "--no-pdf", "--out", str(tmp_path / "out")])
    assert rc == 2 and readme.read_text() == "# a readme with no results block\n"
    assert not (tmp_path / "out").exists()


@pytest.mark.integration
def test_readme_flag_writes_the_block_into_the_page_it_names(tmp_path: Path, capsys) -> None:
    """``--readme PAGE`` fills the run's block in any page (a results folder's own README.md) and
    its begin line then names the command with that page; the text around the block is kept."""
    from reports.markdown import BEGIN, END, blocks
    run = str(Path(__file__).resolve().parents[1] / "results" / "baselines_open_drawer")
    page = tmp_path / "run page" / ".." / "page" / "README.md"
    page.parent.mkdir(parents=True)
    stale = BEGIN.format(run=run, readme="README.md")          # a block moved from another page
    page.write_text(f"# the run\n\n{stale}\nold\n{END.format(run=run)}\n\nprose after\n")
    assert main([run, "--readme", str(page), "--no-pdf", "--out", str(tmp_path / "out")]) == 0
    text = page.read_text()
    named = str(tmp_path / "page" / "README.md")               # normalised: no "run page/.."
    assert blocks(text) == [(run, named)] and BEGIN.format(run=run, readme=named) in text
    assert text.startswith("# the run\n\n") and text.endswith(f"{END.format(run=run)}\n\nprose after\n")
    assert "| VoxAct-B (ours) |" in text and "\nold\n" not in text
    assert f"readme: {page}:" in capsys.readouterr().out


@pytest.mark.integration
def test_the_checkpoint_selection_table_shows_each_strategy_and_its_validation_cost(tmp_path: Path) -> None:
    """sweeps/selection.yaml's three VoxAct-B entries (latest, coordinate, full grid) fill the
    checkpoint-selection table, each row with the mean validation evaluations its selection cost."""
    import yaml
    spec = yaml.safe_load(open(os.path.join(os.path.dirname(__file__), "..", "sweeps", "selection.yaml")))
    assert spec["table"] == "checkpoint-selection"
    keys = [m.get("label", m["name"]) for m in spec["grid"]["methods"]]
    assert keys == ["voxact_b_latest", "voxact_b", "voxact_b_full_grid"]
    # two of the four task columns measured; a row's cost is its cells' mean (9 and 7 evaluations: 8)
    got = {"voxact_b_latest": {"open_drawer": (60.0, 0), "open_jar": (20.0, 0)},
           "voxact_b": {"open_drawer": (68.0, 9), "open_jar": (40.0, 7)},
           "voxact_b_full_grid": {"open_drawer": (72.0, 25), "open_jar": (44.0, 25)}}
    rows = [dict(schema_version=REPORT_SCHEMA_VERSION, table="checkpoint-selection", method=m, task=task,
                 demos=10, variant="", seed=seed, success=v + seed, detector="sim_mask", n_seeds_asked=2,
                 split="test", sim="pybullet", selection_evaluations=n)
            for m, per_task in got.items() for task, (v, n) in per_task.items() for seed in (0, 2)]
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    result = build_report(load_results(run), tmp_path / "out", compile_latex=shutil.which("pdflatex") is not None,
                          labels=LABELS)
    assert result["tables"] == ["checkpoint-selection"] and not result["unplaced"]
    parsed = _parse(_tabular((tmp_path / "out" / "checkpoint-selection.tex").read_text()))
    assert [r[0] for r in parsed["body"]] == ["Latest checkpoints", "Coordinate search (ours, the paper's)",
                                              "Full grid"]
    # columns: open_jar, open_drawer, put_item_in_drawer, hand_over_item (not measured), the cost
    assert [[_number(c) for c in r[1:]] for r in parsed["body"]] == [
        [21.0, 61.0, None, None, 0.0], [41.0, 69.0, None, None, 8.0], [45.0, 73.0, None, None, 25.0]]
    if shutil.which("pdflatex") is not None:
        assert result["pages"] == 1


def test_the_tuned_vs_default_table_sets_the_tuned_entry_beside_the_default(tmp_path: Path) -> None:
    """sweeps/tuned_act.yaml's two ACT entries (the profile's options, and a study's best.yaml
    through options_from) fill the tuned-vs-default table, one row each."""
    import yaml
    spec = yaml.safe_load(open(os.path.join(os.path.dirname(__file__), "..", "sweeps", "tuned_act.yaml")))
    assert spec["table"] == "tuned-vs-default"
    entries = spec["grid"]["methods"]
    assert [m.get("label", m["name"]) for m in entries] == ["act", "act_tuned"]
    assert "options_from" not in entries[0] and entries[1]["options_from"].endswith("best.yaml")
    rows = [dict(schema_version=REPORT_SCHEMA_VERSION, table="tuned-vs-default", method=m, task="open_drawer",
                 demos=10, variant="", seed=0, success=v, detector="", n_seeds_asked=1, split="test",
                 sim="pybullet") for m, v in (("act", 24.0), ("act_tuned", 36.0))]
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    result = build_report(load_results(run), tmp_path / "out", compile_latex=False, labels=LABELS)
    assert result["tables"] == ["tuned-vs-default"] and not result["unplaced"]
    parsed = _parse(_tabular((tmp_path / "out" / "tuned-vs-default.tex").read_text()))
    assert [r[0] for r in parsed["body"]] == ["ACT, profile options", "ACT, tuned options (Optuna)"]
    assert [[_number(c) for c in r[1:]] for r in parsed["body"]] == [[24.0], [36.0]]


def _test_record(store: Store, rid: str, won: Sequence[int], cause: str, n: int = 25) -> dict[str, int]:
    """A test record of ``n`` episodes (layouts 8800000 + i) that succeed on the layouts ``won``, the
    others failing with ``cause``, written through the store; returns its outcome counts."""
    episodes = [{"seed": 8_800_000 + i, "success": i in won, "failure": None if i in won else cause}
                for i in range(n)]
    store.put(rid, {"stage": "test", "split": "test", "episodes": episodes})
    wins = sum(e["success"] for e in episodes)
    return {"success": wins, **({cause: n - wins} if n > wins else {})}


@pytest.mark.integration
def test_the_paper_s_orderings_checked_on_a_run_with_evidence_for_each_disagreement(tmp_path: Path) -> None:
    """``--compare-paper`` adds the ordering page: each claim of the paper (VoxAct-B above every
    baseline, each ablation below it, 100 demos above 10) that involves a cell of the run, with
    the verdict, the gaps' intervals from the test records' episodes, the claims' Holm-adjusted
    p-values and, for a disagreement, the outcomes of the cells involved. The scripted VoxPoser is
    an upper bound: never a baseline, a line of its own. Two cells at 0% are uninformative."""
    from reports.claims import cell_evidence, claims, family_size
    store = Store(str(tmp_path / "run"))
    rows = []

    def row(method, task, demos, won, cause, table="sim-results", detector="", waypoint_miss="", variant="",
            tags=None, trains=True):
        rid = f"test-{len(rows):012d}"
        failures = _test_record(store, rid, won, cause)
        rows.append(dict(schema_version=REPORT_SCHEMA_VERSION, table=table, method=method, task=task, demos=demos,
                         variant=variant, seed=0, success=4.0 * len(won), detector=detector, n_seeds_asked=1,
                         split="test", sim="pybullet", failures=json.dumps(failures), waypoint_miss=waypoint_miss,
                         episodes=25, record=rid, runner=method, tags=json.dumps(tags or {}), trains=trains))
    row("voxact_b", "open_drawer", 10, range(17), "not_stabilized", detector="sim_mask",
        waypoint_miss=json.dumps({"acting": [0.012, 0.004, 0.05], "stabilizing": [0.0734, 0.2]}))
    row("act", "open_drawer", 10, range(19), "drawer_not_open")          # above VoxAct-B by 2 layouts
    row("voxposer", "open_drawer", 10, range(25), "plan_failed", detector="sim_mask",
        tags={"detector": "sim_mask", "lmp": "scripted"}, trains=False)   # a perfect LLM: an upper bound
    row("voxact_b", "put_item_in_drawer", 10, range(5), "ik_failed")
    row("act", "put_item_in_drawer", 10, range(3), "drawer_not_open")
    row("voxact_b", "open_jar", 10, range(10), "lid_on")
    row("act", "open_jar", 10, range(2), "lid_on")
    row("voxact_b", "open_drawer", 10, range(17), "not_stabilized", table="abl-results")
    row("voxact_b_wo_vlm", "open_drawer", 10, range(5), "ik_failed", table="abl-results")
    # the appendix's variant orderings
    row("voxact_b", "open_drawer", 10, range(16), "drawer_not_open", table="single-camera")
    row("voxact_b", "open_drawer", 10, range(10), "drawer_not_open", table="single-camera", variant="single_camera")
    row("voxact_b", "open_drawer", 10, range(12), "drawer_not_open", table="auto-alpha", variant="auto_alpha")
    row("act", "open_jar", 100, range(10), "lid_on", table="ablation_act_diffusion", variant="fas")
    row("act", "open_jar", 100, range(5), "lid_on", table="ablation_act_diffusion", variant="fas_nsv")
    for variant in ("fas", "fas_nsv"):                                    # both at the floor
        row("diffusion_policy", "open_jar", 100, (), "lid_on", table="ablation_act_diffusion", variant=variant)
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    agg = aggregate(load_results(run))
    every = claims(agg, aggregate(load_paper()), cell_evidence(run), LABELS)
    got = {c.claim: c for c in every if c.kind == "claim"}
    # VoxPoser has a line of its own against VoxAct-B where it was measured, as an upper bound
    assert [c.claim for c in every if c.kind == "upper_bound"] == [
        c.claim for c in every if c.kind == "upper_bound" and "open_drawer" in c.claim] and \
        sum(c.kind == "upper_bound" for c in every) == 1
    od = got["VoxAct-B above every baseline on open_drawer, 10 demos"]
    assert od.verdict == "disagrees" and "(1 of the paper's 3 measured)" in od.ours
    assert "VoxPoser 100.0" not in od.ours and "VoxPoser: an upper bound here, not counted as a baseline" in od.ours
    assert ("VoxAct-B (ours): 17/25 success (8 not_stabilized), waypoint miss cm: "
            "acting 1.2/0.4/5.0, stabilizing 7.3/20.0" in od.evidence)
    assert od.evidence.endswith("ACT w/Transformers: 19/25 success (6 drawer_not_open)") and "VoxPoser" not in od.evidence
    # the two layouts ACT wins alone (paired) are within noise
    assert od.noise == "within" and od.gaps[0].startswith("-8.0 [") and od.p_holm > 0.05
    assert got["VoxAct-B above every baseline on open_jar, 10 demos"].verdict == "agrees"
    assert got["VoxAct-B above VoxAct-B w/o VLMs on open_drawer, 10 demos"].verdict == "agrees"
    # how sure each call is: 40 vs 8 and 68 vs 20, on paired layouts, stand beyond noise after Holm's
    # correction over the page's claims; 20 vs 12 does not
    assert got["VoxAct-B above every baseline on open_jar, 10 demos"].noise == "beyond"
    assert got["VoxAct-B above every baseline on open_jar, 10 demos"].shown_verdict == "agrees (beyond noise)"
    assert od.shown_verdict == "disagrees (within noise)"
    assert got["VoxAct-B above VoxAct-B w/o VLMs on open_drawer, 10 demos"].noise == "beyond"
    put = got["VoxAct-B above every baseline on put_item_in_drawer, 10 demos"]
    assert put.verdict == "agrees" and put.noise == "within"
    tested = [c for c in got.values() if c.p is not None]
    assert family_size(list(got.values())) == len(tested) == sum(c.verdict != "not measured" for c in got.values())
    assert all(c.p_holm >= c.p for c in tested) and max(c.p_holm for c in tested) <= 1.0
    assert got["VoxAct-B (ours): 100 demos above 10 on open_drawer (the paper: not so)"].verdict == "not measured"
    cams = got["VoxAct-B (ours): front and wrist cameras above the front camera alone on open_drawer"]
    assert cams.verdict == "agrees" and cams.ours.startswith("3 cameras 64.0") and "front only 40.0" in cams.ours
    alpha = got["VoxAct-B (ours): the predefined alpha above the VLM-estimated one on open_drawer"]
    assert alpha.verdict == "not measured" and alpha.evidence == "no result for predefined alpha"
    fas = got["ACT w/Transformers: FAS+NSV above FAS on open_jar"]
    assert fas.verdict == "disagrees" and fas.paper == "FAS+NSV 56.0 (5 seeds) vs FAS 31.2 (5 seeds)"
    assert fas.evidence == "FAS+NSV: 5/25 success (20 lid_on); FAS: 10/25 success (15 lid_on)"
    floor = got["Diffusion Policy: FAS+NSV above FAS on open_jar"]        # 0% against 0%: no information
    assert floor.verdict == "uninformative" and floor.noise == "" and floor.shown_verdict == "uninformative"
    assert floor.gaps == ("+0.0 (uninformative: both at the floor (0%))",)
    assert not any("FAS" in c and "open_drawer" in c for c in got)   # none of its cells measured
    assert not any("hand_over_item" in c for c in got)            # nothing of it measured: not listed
    assert not any(c.startswith("VoxPoser: 100 demos") for c in got)   # the paper's tie orders nothing
    # the upper bound's own line: a comparison with a reference, not a verdict on the paper
    bounds = [c for c in claims(agg, aggregate(load_paper()), cell_evidence(run), LABELS) if c.kind == "upper_bound"]
    assert [b.claim for b in bounds] == [
        "VoxAct-B (ours) against the scripted VoxPoser upper bound on open_drawer, 10 demos"]
    assert bounds[0].verdict == ("below the scripted VoxPoser upper bound (its 95% interval excludes zero)")
    assert bounds[0].gaps[0].startswith("-32.0 [") and "perfect LLM" in bounds[0].evidence
    # a VoxPoser with a language model is a baseline like any other
    evidence = cell_evidence(run)
    evidence[("sim-results", "voxposer", "open_drawer", 10, "")].upper_bound = None
    with_llm = {c.claim: c for c in claims(agg, aggregate(load_paper()), evidence, LABELS)}
    assert "VoxPoser 100.0 [sim_mask stand-in]" in with_llm["VoxAct-B above every baseline on open_drawer, 10 demos"].ours
    assert not any(c.kind == "upper_bound" for c in with_llm.values())
    # the same records give the same page
    again = {c.claim: c for c in claims(agg, aggregate(load_paper()), cell_evidence(run), LABELS)
             if c.kind == "claim"}
    assert again == got
    pdf = shutil.which("pdflatex") is not None
    result = build_report(load_results(run), tmp_path / "out", compare_paper=True, run_dir=run, labels=LABELS,
                          compile_latex=pdf)
    assert result["tables"][-1] == "ordering" and (tmp_path / "out" / "ordering.md").is_file()
    md = (tmp_path / "out" / "ordering.md").read_text()
    assert "| VoxAct-B above every baseline on open_drawer, 10 demos |" in md
    assert "| agrees (within noise) |" in md and "| agrees (beyond noise) |" in md and "| uninformative |" in md
    assert "paired cluster bootstrap" in md and f"Holm's correction over the family of this page's {len(tested)} claims" in md
    assert "| comparison with an upper bound (not a claim of the paper) |" in md
    tex = (tmp_path / "out" / "ordering.tex").read_text()
    assert r"\begin{landscape}" in tex and r"\footnotesize" in tex and r"\begin{longtable}" in tex
    assert r"\resizebox" not in tex and r"\scriptsize" not in tex      # 8 pt, never shrunk to the page
    if pdf:
        assert result["pages"] >= len(result["tables"])
        pngs = sorted((tmp_path / "out").glob("tables-p*.png"), key=lambda p: int(p.stem[8:]))
        assert len(pngs) == result["pages"]
        from PIL import Image
        width, height = Image.open(pngs[-1]).size
        assert width > height                                              # the ordering page: landscape


COMMITTED_RUNS = sorted(p.parent.parent.name for p in
                        (Path(__file__).resolve().parents[1] / "results").glob("*/results/results.parquet"))


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("run", COMMITTED_RUNS)
def test_the_report_builds_from_each_committed_run(run: str, tmp_path: Path, capsys) -> None:
    """What a fresh clone's ``python -m harness report results/RUN --compare-paper`` does: every
    table with data, the ordering page where the run has cells of the paper's claims, compiled to
    a PDF of one page a table (the ordering's long table: as many landscape pages as it needs),
    nothing unplaced."""
    from tests import report_digests
    assert report_digests.build(run, tmp_path / "out") == 0
    out = capsys.readouterr().out
    assert "fit no table cell" not in out
    tables = [p.stem for p in (tmp_path / "out").glob("*.tex") if p.stem != "tables"]
    assert tables and (tmp_path / "out" / "ordering.md").is_file() == ("ordering" in tables)
    assert run != "baselines_open_drawer" or "ordering" in tables       # its cells are the paper's
    if shutil.which("pdflatex") is not None:
        assert (tmp_path / "out" / "tables.pdf").is_file()
        _assert_one_page_a_table(tmp_path / "out", tables, out)
    # byte for byte the report the committed digests describe: a change that moves no result
    # moves no report (a deliberate one records them again: python -m tests.report_digests --write)
    recorded = json.loads(report_digests.DIGESTS.read_text())
    diff = report_digests.differences(run, report_digests.digests(tmp_path / "out"), recorded,
                                      pdf=shutil.which("pdflatex") is not None)
    assert not diff, f"the report of results/{run} changed: {diff}"


def _assert_one_page_a_table(out_dir: Path, tables: list[str], stdout: str) -> None:
    """A PNG per page of the PDF: one page a table, the ordering page's long table one or more."""
    pages = len(list(out_dir.glob("tables-p*.png")))
    assert f"({pages} pages" in stdout
    assert pages == len(tables) if "ordering" not in tables else pages >= len(tables)


@pytest.mark.integration
@pytest.mark.slow
def test_one_report_of_several_committed_runs(tmp_path: Path, capsys) -> None:
    """``python -m harness report RUN RUN ... --out DIR``: one PDF of every table the runs feed and
    one ordering page; the VoxAct-B cell that Table 1 and the selection sweep share counts once
    in the checkpoint evaluations. Two folders holding one cell's seed (two measurements of it)
    are refused, as is a combined report without --out or with --readme; nothing is written."""
    root = Path(__file__).resolve().parents[1] / "results"
    runs = [str(root / r) for r in ("table1-cpu", "ablations-cpu", "selection-cpu", "cross_sim-cpu", "tuned_act-cpu")]
    pdf = shutil.which("pdflatex") is not None
    rc = main([*runs, "--compare-paper", "--out", str(tmp_path / "all")] + ([] if pdf else ["--no-pdf"]))
    assert rc == 0
    out = capsys.readouterr().out
    assert "fit no table cell" not in out
    tables = sorted(p.stem for p in (tmp_path / "all").glob("*.tex") if p.stem != "tables")
    singles = set()
    for r in runs:
        assert main([r, "--compare-paper", "--no-pdf", "--out", str(tmp_path / Path(r).name)]) == 0
        singles |= {p.stem for p in (tmp_path / Path(r).name).glob("*.tex") if p.stem != "tables"}
    assert tables == sorted(singles)                     # every table of every run, once
    assert {"sim-results", "abl-results", "cross-sim", "checkpoint-selection", "tuned-vs-default",
            "ordering"} <= set(tables)
    # the ordering page: Table 1's claims and the ablations' (each run's own rows, no other; their
    # Holm-adjusted p-values are the larger family's)
    def rows(d):
        return {line.split(" | ")[0] for line in (tmp_path / d / "ordering.md").read_text().splitlines()
                if line.startswith("| ") and not line.startswith(("| claim |", "| comparison with"))}
    assert rows("all") == rows("table1-cpu") | rows("ablations-cpu")
    if pdf:
        _assert_one_page_a_table(tmp_path / "all", tables, out)
    capsys.readouterr()
    # a clash: Table 1's open_drawer cells, measured again (task v2) in baselines_open_drawer
    rc = main([runs[0], str(root / "baselines_open_drawer"), "--out", str(tmp_path / "clash")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "is in both" in err[0] and "seed 0" in err[0]
    assert not (tmp_path / "clash").exists()
    assert main(runs[:2]) == 2 and "--out" in capsys.readouterr().err
    assert main([*runs[:2], "--readme", str(tmp_path / "README.md"), "--out", str(tmp_path / "x")]) == 2
    assert "--readme" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_a_checkpoint_cell_evaluated_differently_in_two_runs_is_kept_for_each(tmp_path: Path) -> None:
    from reports.results import _merge_checkpoints
    a = pd.DataFrame({"cell": ["c", "c", "d"], "policy": ["acting"] * 3, "checkpoint_step": [1, 2, 1],
                      "success": [10.0, 20.0, 5.0], "chosen": [False, True, True]})
    b = a.assign(success=[10.0, 30.0, 5.0])             # cell c's second checkpoint scored otherwise
    got = _merge_checkpoints([(Path("runs/one"), a), (Path("runs/two"), b)])
    assert sorted(set(got["cell"])) == ["c", "c (two)", "d"]
    assert len(got) == 5                                  # d once: the same evaluations in both


# ----------------------------------------------------------------------------- issue 43: what was measured

def _run_with_records(run: Path) -> Path:
    """A run folder as the harness writes it (results.parquet, one test record per row with the
    resolved configuration): VoxAct-B with 2 seeds on Open Jar and 1 on Open Drawer (the sweep
    asked for 3), ACT with 2 on Open Jar, and VoxPoser with scripted programs (an upper bound, at
    100 %) on Open Drawer; 25 test episodes a seed."""
    cells = [("voxact_b", "open_jar", [40.0, 48.0]), ("voxact_b", "open_drawer", [64.0]),
             ("act", "open_jar", [8.0, 4.0]), ("voxposer", "open_drawer", [100.0])]
    configs = {"voxact_b": {"steps": 10_000, "batch_size": 2, "profile": "cpu", "latents": 128},
               "act": {"steps": 5_000, "batch_size": 16, "profile": "cpu", "hidden_dim": 128}}
    tags = {"voxact_b": {"detector": "sim_mask", "crop": True}, "act": {},
            "voxposer": {"detector": "sim_mask", "lmp": "scripted"}}
    policies = {"voxact_b": ["acting", "stabilizing"], "act": ["policy"], "voxposer": []}
    parameters = {"voxact_b": 1_021_345, "act": 853_210}
    (run / "records").mkdir(parents=True)
    rows = []
    for method, task, per_seed in cells:
        for seed, success in enumerate(per_seed):
            rid = f"test-{method}-{task}-{seed}"
            record = {"id": rid, "stage": "test", "method": method, "profile": "cpu"}
            if method in configs:
                record["config"] = {**configs[method], "seed": seed}
            record["checkpoints"] = {p: {"step": 10, "train": f"train-{method}-{task}-{seed}-{p}"} for p in policies[method]}
            for p, c in record["checkpoints"].items():     # the trainings behind it, with their size
                train = {"id": c["train"], "stage": "train", "policy": p, "training": {"parameters": parameters[method]}}
                (run / "records" / f"{c['train']}.json").write_text(json.dumps(train))
            (run / "records" / f"{rid}.json").write_text(json.dumps(record))
            rows.append(dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=method, task=task,
                             demos=10, variant="", seed=seed, success=success,
                             detector=str(tags[method].get("detector", "")), n_seeds_asked=1 if method == "voxposer"
                             else 3, split="test", runner=method, profile="cpu", episodes=25, record=rid,
                             tags=json.dumps(tags[method]), trains=method != "voxposer", sim="pybullet",
                             checkpoints=json.dumps({p: {"step": 10} for p in policies[method]}),
                             failures=json.dumps({"success": round(success / 4)}), method_label=LABELS[method]))
    return _write_run(run, pd.DataFrame(rows))


def test_captions_state_the_seeds_episodes_profiles_and_stand_ins_the_records_have(tmp_path: Path) -> None:
    """The caption states the seeds and episodes the cells have (1-2 seeds, 25 episodes each; not
    the 3 the sweep asked for), a cell with another count shows its own, each row's profile says
    what it ran (its records' training steps, batch size, policies and the trainable parameters
    its train records state, beside the paper profile's), and each stand-in has a mark and a line in the legend saying what it replaces."""
    from harness.hparams import paper_profiles
    from reports.captions import caption_facts
    run = _run_with_records(tmp_path / "run")
    paper_configs = paper_profiles()
    build_report(load_results(run), tmp_path / "out", compile_latex=False, labels=LABELS, paper_configs=paper_configs)
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    caption = " ".join(tex[tex.index(r"\caption{"):].split())
    assert ("Test success rate (\\%) on 25 test episodes a seed, mean over 2 training seeds; a cell with another "
            "count shows its own as a subscript (1-2 seeds in all); the sweep asked for 3 seeds a cell.") in caption
    parsed = _parse(_tabular(tex))
    grid = {_unwrap(r[0]): r[1:] for r in parsed["raw"]}
    vox = grid["VoxAct-B (ours)"]
    assert vox[2] == r"\textbf{64.0}$_{\mathrm{1\ seed}}$"                 # its own count: 1 seed
    assert vox[0] == r"\textbf{44.0}"                                     # 2 seeds, as the caption says
    p = paper_configs["voxact_b"]
    assert (f"VoxAct-B (ours): cpu profile, 10,000 training steps of batch 2 for each policy, 1.02 M trainable "
            f"parameters each (acting, stabilizing; the paper profile: {p['steps']:,} of batch {p['batch_size']})") in caption
    assert ("ACT w/Transformers: cpu profile, 5,000 training steps of batch 16, 853 k trainable parameters "
            "(the paper profile:") in caption
    assert "VoxPoser: trains nothing" in caption
    # the stand-ins: one mark each, on the row where all its cells share it, and a legend
    assert r"Stand-ins: $^{a}$\,the renderer's instance mask in place of OWL-ViT + SAM; $^{b}$\,programs written in " \
           r"Python in place of GPT-4 (a perfect LLM); $^{c}$\,a learned word embedding in place of CLIP RN50's " \
           r"text features; $^{d}$\,a randomly initialised ResNet-18 in place of ImageNet weights." in caption
    labels = [r[0] for r in parsed["raw"]]
    assert r"\rowcolor{lightgreen} VoxAct-B (ours)$^{a,c}$" in labels and "ACT w/Transformers$^{d}$" in labels
    # the same facts for the other pages (reports/html.py): plain text
    facts = caption_facts(aggregate(load_results(run)), "sim-results", labels=LABELS, paper_configs=paper_configs)
    assert (facts.seeds, facts.seed_counts, facts.episodes, facts.seeds_asked) == (2, (1, 2), 25, (3,))
    assert facts.sentences()[0] == ("Test success rate (%) on 25 test episodes a seed, mean over 2 training seeds; "
                                    "a cell with another count shows its own (1-2 seeds in all); the sweep asked "
                                    "for 3 seeds a cell.")
    assert [(n.mark, n.short) for n in facts.stand_ins] == [("a", "simulator mask"), ("b", "scripted programs"),
                                                             ("c", "learned word embedding"),
                                                             ("d", "random-init ResNet-18")]
    agg = aggregate(load_results(run))
    one = agg[(agg["method"] == "voxact_b") & (agg["task"] == "open_drawer")].iloc[0]
    assert facts.cell_note(one) == "1 seed" and facts.cell_marks(one) == ("a", "c")


@pytest.mark.integration
def test_an_upper_bound_is_marked_never_bold_and_never_the_best_of_its_column(tmp_path: Path) -> None:
    """VoxPoser with scripted programs (a perfect LLM) at 100 % on Open Drawer: its row stays in
    the paper's place, in italics and marked "(upper bound)", its cell is not bold, and the best
    of the learned methods (VoxAct-B's 64) is; the README block names it an upper bound too."""
    from reports.markdown import results_markdown
    run = _run_with_records(tmp_path / "run")
    build_report(load_results(run), tmp_path / "out", compile_latex=shutil.which("pdflatex") is not None,
                 labels=LABELS)
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    parsed = _parse(_tabular(tex))
    labels = [r[0] for r in parsed["raw"]]
    row = labels.index(r"\textit{VoxPoser}$^{a,b}$ \textit{(upper bound)}")
    assert row == 2                                                      # the paper's row order kept
    assert parsed["body"][row][3] == "100.0" and not any(parsed["bold"][row])
    vox = next(i for i, lab in enumerate(labels) if "VoxAct-B" in lab)
    assert parsed["bold"][vox][3] and parsed["body"][vox][3] == "64.0"   # the best of the baselines and ours
    caption = " ".join(tex[tex.index(r"\caption{"):].split())
    assert ("Upper bound (in italics, never bold, never a baseline): VoxPoser: scripted programs in place of the "
            "language model (a perfect LLM).") in caption
    md = results_markdown(run, LABELS)
    line = next(ln for ln in md.splitlines() if ln.startswith("| VoxPoser"))
    assert line.startswith("| VoxPoser (upper bound) | simulator mask, scripted programs | open_drawer |")
    vox_lines = [ln for ln in md.splitlines() if ln.startswith("| VoxAct-B")]
    assert "| 2 x 25 |" in vox_lines[1] and "| 1 x 25 |" in vox_lines[0]     # open_drawer, then open_jar
    assert ("Stand-ins: simulator mask: the renderer's instance mask in place of OWL-ViT + SAM; scripted programs: "
            "programs written in Python in place of GPT-4 (a perfect LLM);") in md
    assert "Upper bound (never bold, never a baseline): VoxPoser: scripted programs in place of the language model" in md


# ----------------------------------------------------------------------------- issue 43: a clone alone

def _clone(tmp_path: Path) -> Path:
    """``git clone`` of this repository's HEAD (what is committed) into an empty folder."""
    root = Path(__file__).resolve().parents[1]
    git = shutil.which("git")
    if git is None or subprocess.run([git, "-C", str(root), "rev-parse", "--git-dir"], capture_output=True).returncode:
        if IN_CI:
            pytest.fail("the repository is not a git clone (CI runs from one)")
        pytest.skip("not a git clone")
    clone = tmp_path / "clone"
    subprocess.run([git, "clone", "--quiet", str(root), str(clone)], check=True, capture_output=True, timeout=300)
    return clone


@pytest.mark.integration
@pytest.mark.slow
def test_a_clone_with_nothing_beside_it_builds_the_paper_report(tmp_path: Path) -> None:
    """The paper's numbers come with the repository: `python -m harness report --paper` run in a
    fresh clone, the clone first on PYTHONPATH, nothing else in the clone's parent folder (no
    shared folder beside it), writes every published table; and no tracked file names that
    folder."""
    clone = _clone(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clone"]
    import sys
    env = {**os.environ, "PYTHONPATH": str(clone), "OMP_NUM_THREADS": "1"}
    where = subprocess.run([sys.executable, "-c", "import reports.published as p; print(p.default_paper_path())"],
                           cwd=clone, env=env, capture_output=True, text=True, timeout=120)
    assert where.returncode == 0 and Path(where.stdout.strip()) == clone / "reports" / "paper" / "published_results.yaml"
    out = tmp_path / "paper-report"
    r = subprocess.run([sys.executable, "-m", "harness", "report", "--paper", "--out", str(out), "--no-pdf"],
                       cwd=clone, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(p.stem for p in out.glob("*.tex") if p.stem != "tables") == sorted(PUBLISHED_TABLES)
    mentions, needle = [], b"../" + b"shared"       # spelt in two, so that this file does not name it
    for name in subprocess.run(["git", "-C", str(clone), "ls-files", "-z"], capture_output=True, check=True,
                               timeout=120).stdout.decode().split("\0"):
        if name and needle in (clone / name).read_bytes():
            mentions.append(name)
    assert not mentions, mentions


# ----------------------------------------------------------------------------- issue 43: pages and figures

@pytest.fixture(scope="module")
def table1_cells() -> dict[str, Any]:
    """The committed Table 1 results (cpu profile) and the paper's, aggregated as the report does."""
    from reports.results import load_runs
    df, labels, _ = load_runs([Path(__file__).resolve().parents[1] / "results" / "table1-cpu"])
    return {"agg": aggregate(df), "paper": aggregate(load_paper()), "labels": {**LABELS, **labels}}


def _legend_texts(fig: Any) -> list[str]:
    return [t.get_text() for lg in fig.legends for t in lg.get_texts()]


def _legend_title(fig: Any) -> str:
    return "\n".join(lg.get_title().get_text() for lg in fig.legends)


@pytest.mark.integration
def test_success_vs_demos_names_stand_ins_upper_bounds_bars_and_the_paper(table1_cells: dict[str, Any]) -> None:
    """Every method named with its stand-ins (VoxPoser never plainly: its scripted programs are a
    perfect-LLM upper bound), the bars said (std over 2 seeds; none on a 1-seed point), and
    with the paper's cells each method's published values as hollow markers in its colour."""
    agg, paper, labels = table1_cells["agg"], table1_cells["paper"], table1_cells["labels"]
    fig = success_vs_demos_figure(agg, labels=labels, paper_agg=paper)
    texts = _legend_texts(fig)
    assert "VoxPoser (scripted programs: perfect-LLM upper bound; simulator mask)" in texts
    assert "VoxAct-B (ours; simulator mask; learned word embedding)" in texts
    assert "ACT w/Transformers (random-init ResNet-18)" in texts
    assert not any(t in ("VoxPoser", "VoxAct-B (ours)", "ACT w/Transformers") for t in texts)
    assert "paper (5 seeds), in each method's colour" in texts
    title = _legend_title(fig)
    assert "bars: std over 2 training seeds; no bar on a point of 1 seed or a method that trains nothing" in title
    # the paper's VoxAct-B on Open Drawer: hollow markers at 73.6 and 72.8, in VoxAct-B's colour
    ax = next(a for a in fig.axes if a.get_title() == "Open Drawer")
    ours = next(c for c in ax.containers if isinstance(c, ErrorbarContainer)
                and c.get_label() == "VoxAct-B (ours; simulator mask; learned word embedding)")
    hollow = [ln for ln in ax.get_lines() if ln.get_markerfacecolor() == "none" and ln.get_linestyle() == "--"]
    theirs = [ln for ln in hollow if list(ln.get_ydata()) == [73.6, 72.8]]
    assert len(theirs) == 1 and theirs[0].get_color() == ours.lines[0].get_color()
    # without the paper's cells: no hollow markers, no paper entry
    bare = success_vs_demos_figure(agg, labels=labels)
    assert not any(ln.get_markerfacecolor() == "none" for a in bare.axes for ln in a.get_lines())
    assert not any(t.startswith("paper") for t in _legend_texts(bare))


def test_a_figure_of_one_seed_a_point_says_it_has_no_bars() -> None:
    rows = [dict(table="sim-results", method="act", task="open_jar", demos=d, variant="", seed=0, success=s,
                 detector="", n_seeds_asked=1, trains=True) for d, s in ((10, 4.0), (100, 30.0))]
    fig = success_vs_demos_figure(aggregate(pd.DataFrame(rows)), labels=LABELS)
    assert "no error bars: every point is one training seed" in _legend_title(fig)
    assert not [c for a in fig.axes for c in a.containers if isinstance(c, ErrorbarContainer) and c.has_yerr]


def test_success_vs_alpha_sets_the_paper_s_alphas_beside_ours() -> None:
    from reports.figures import success_vs_alpha_figure
    rows = [dict(table="auto-alpha", method="voxact_b", task="open_drawer", demos=10, variant=v, seed=s,
                 success=x + s, detector="sim_mask", n_seeds_asked=2)
            for v, x in (("alpha=0.3", 50.0), ("alpha=0.5", 60.0), ("auto_alpha", 30.0)) for s in range(2)]
    fig = success_vs_alpha_figure(aggregate(pd.DataFrame(rows)), LABELS, aggregate(load_paper()),
                                  read_paper_yaml()["implementation"]["alpha"])
    texts = _legend_texts(fig)
    assert "paper (3 seeds), auto $\\alpha$" in texts and "paper (3 seeds), predefined $\\alpha$" in texts
    (ax,) = fig.axes
    marker = next(ln for ln in ax.get_lines() if ln.get_label() == "paper (3 seeds), predefined $\\alpha$")
    assert (list(marker.get_xdata()), list(marker.get_ydata())) == ([0.4], [73.6])
    assert marker.get_markerfacecolor() == "none"
    assert "bars: std over 2 training seeds" in _legend_title(fig)


@pytest.mark.integration
def test_index_html_shows_seeds_profile_stand_ins_upper_bounds_and_the_paper(table1_cells: dict[str, Any],
                                                                            tmp_path: Path) -> None:
    """index.html's Table 1: each cell's seeds, the paper's value beneath (--compare-paper), the
    rows named with their stand-ins, the upper bounds (VoxPoser, the expert) as reference rows
    below the others, and beneath the table its profile, training steps, episodes, the stand-ins
    by what they replace and what the section mark says."""
    from html.parser import HTMLParser

    from reports.html import write_pages
    agg, paper, labels = table1_cells["agg"], table1_cells["paper"], table1_cells["labels"]
    write_pages(tmp_path, agg=agg, table_ids=["sim-results"], figures={}, labels=labels, title="t1",
                paper_agg=paper)
    page = (tmp_path / "index.html").read_text()

    class Rows(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[tuple[str, list[str]]] = []
            self._cls, self._cells, self._text = "", None, None

        def handle_starttag(self, tag, attrs):
            if tag == "tr":
                self._cls, self._cells = dict(attrs).get("class", ""), []
            elif tag == "td":
                self._text = []

        def handle_endtag(self, tag):
            if tag == "td" and self._cells is not None:
                self._cells.append(" ".join("".join(self._text).split()))
                self._text = None
            elif tag == "tr" and self._cells:
                self.rows.append((self._cls, self._cells))
                self._cells = None

        def handle_data(self, data):
            if self._text is not None:
                self._text.append(data)

    parser = Rows()
    parser.feed(page)
    rows = {cells[0]: (cls, cells[1:]) for cls, cells in parser.rows}
    voxact = rows["VoxAct-B (ours; simulator mask; learned word embedding)"]
    # Open Jar 10 demos: two seeds, the paper's 40.0 beneath; Open Drawer 10 demos: the section mark
    assert voxact[0] == "" and voxact[1][0] == "58.0 ± 8.5 n=2 paper 40.0"
    assert voxact[1][2].startswith("62.0 ± 2.8 n=2 §") and voxact[1][2].endswith("paper 73.6")
    voxposer = rows["VoxPoser (scripted programs: perfect-LLM upper bound; simulator mask)"]
    assert voxposer[0] == "reference" and voxposer[1][0] == "88.0 1 eval. paper 8.0"
    expert = rows["Scripted expert (reference, not in the paper; upper bound: the scripted expert reads the "
                  "simulator's state)"]
    assert expert[0] == "reference" and "paper" not in expert[1][0]
    order = [name for name, _ in rows.items()]
    assert order.index(next(n for n in order if n.startswith("VoxPoser"))) > order.index(
        next(n for n in order if n.startswith("VoxAct-B")))                       # upper bounds last
    assert "VoxPoser</td>" not in page and ">VoxAct-B (ours)<" not in page
    import html as html_text
    facts = html_text.unescape(re.search(r'<p class="facts" id="facts-sim-results">(.*?)</p>', page).group(1))
    for needle in ("25 test episodes a seed, mean \u00b1 standard deviation over 2 training seeds; a cell with "
                   "another count shows its own as n= (1-2 seeds in all)",
                   "VoxAct-B (ours): cpu profile, 10,000 training steps", "Bimanual PerActs: cpu profile, 2,000 training",
                   "ACT w/Transformers: cpu profile, 5,000 training steps",
                   "<b>simulator mask</b>: the renderer's instance mask in place of OWL-ViT + SAM",
                   "<b>scripted programs</b>: programs written in Python in place of GPT-4 (a perfect LLM)",
                   "Upper bounds (never bold, never a baseline): VoxPoser: scripted programs",
                   "the paper's value (mean over 5 training seeds",
                   "\u00a7 not traceable to one clean commit's code: records made from a tree with uncommitted "
                   "changes (demos at 3184ed2)"):
        assert needle in facts, (needle, facts)
    assert "VoxPoser, Scripted expert, No-op: train nothing" in facts          # no training steps for them
    assert "one evaluation (\u201c1 eval.\u201d)" in facts
    # without the paper: no paper values
    write_pages(tmp_path / "bare", agg=agg, table_ids=["sim-results"], figures={}, labels=labels, title="t1")
    assert 'class="paper"' not in (tmp_path / "bare" / "index.html").read_text()


def test_the_detection_page_is_generated_from_its_json_files(tmp_path) -> None:
    """results/detection-cpu/README.md's table is what ``python -m reports.detection`` writes from
    the folder's JSON files (the committed page is not edited by hand between the markers)."""
    import shutil

    from reports.detection import write
    src = Path(__file__).resolve().parents[1] / "results" / "detection-cpu"
    dst = tmp_path / "detection-cpu"
    shutil.copytree(src, dst)
    write(dst)
    assert (dst / "README.md").read_text() == (src / "README.md").read_text(), \
        "stale: python -m reports.detection results/detection-cpu"
    page = (dst / "README.md").read_text()
    for task in ("open_drawer", "put_item_in_drawer", "open_jar", "hand_over_item"):
        # one sim_mask row per set of test scenes (the training scenes' appearance; new ones on two tasks)
        assert page.count(f"| {task} | `sim_mask` | - (the renderer's instance mask) | the training scenes' appearance") == 1
        assert f"| {task} | `learned`" in page
    assert page.count("| `sim_mask` | - (the renderer's instance mask) | random: ") == 2


def test_compute_counts_each_planned_stage_once_with_its_cpus_and_segments(tmp_path: Path) -> None:
    """reports/compute.py over a hand-written folder: a demos stage two cells share counts once, a
    resumed training adds its earlier segments (or says it cannot), two selections that share a
    validation evaluation count it once, a sharded test is its record (its shards are not counted
    again), CPUs come from the record or else spec.yaml, and only estimated stages enter the
    estimate's comparison."""
    import yaml

    from reports.compute import compute
    rec = tmp_path / "records"
    rec.mkdir()
    docs = {
        "demos-a": {"stage": "demos", "wall_s": 360.0, "estimate_s": 300.0, "cpus": 1.0},
        "train-1": {"stage": "train", "wall_s": 3600.0, "resumed_wall_s": 3600.0, "cpus": 2.0, "estimate_s": 7200.0,
                    "training": {"resumed_at": [500]}},
        "train-2": {"stage": "train", "wall_s": 1800.0, "training": {"resumed_at": [100]}},   # before elapsed was kept
        "select-1": {"stage": "select", "wall_s": 99.0, "evaluations": [{"records": ["eval-x"]}, {"records": ["eval-y"]}]},
        "select-2": {"stage": "select", "wall_s": 99.0, "evaluations": [{"records": ["eval-x"]}]},
        "eval-x": {"stage": "eval", "wall_s": 720.0}, "eval-y": {"stage": "eval", "wall_s": 360.0},
        "test-1": {"stage": "test", "wall_s": 720.0, "shards": ["shard-test-1-0-5"], "estimate_s": 360.0},
        "shard-test-1-0-5": {"stage": "shard", "wall_s": 720.0},
    }
    for sid, d in docs.items():
        (rec / f"{sid}.json").write_text(json.dumps(d))
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump({"resources": {"train": {"cpus": 4}, "select": {"cpus": 1}}}))
    stage = lambda sid, kind: {"id": sid, "kind": kind}        # noqa: E731
    plan = {"cells": [
        {"id": "m/t/d10/s0", "stages": [stage("demos-a", "demos"), stage("train-1", "train"), stage("select-1", "select"),
                                        stage("test-1", "test"), stage("shard-test-1-0-5", "shard")]},
        {"id": "m/t/d10/s1", "stages": [stage("demos-a", "demos"), stage("train-2", "train"), stage("select-2", "select"),
                                        stage("test-2", "test")]},                  # not tested yet
        {"id": "x/t/d10/s0", "available": False, "stages": []}]}
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    got = compute(tmp_path)
    assert (got.cells_planned, got.cells_measured, got.seeds) == (2, 1, {"m/t/d10": 1})
    assert got.stages == 6 and got.without_estimate == 3 and got.last_segment_only == 1
    assert got.spent_h == pytest.approx({"demos": 0.1, "train": 4.0 + 2.0, "select": 0.3, "test": 0.2})
    assert got.estimated_h == pytest.approx(300 / 3600 + 4.0 + 0.1)
    assert got.estimated_spent_h == pytest.approx(0.1 + 4.0 + 0.2)
    text = got.sentence()
    assert text.startswith("Compute: 1 of 2 planned cells measured (1 seed each); their 6 stages spent 6.60 CPU-hours")
    assert "3 recorded no estimate" in text and "1 resumed training counts only the last segment" in text


def _tuned_run(run_dir: Path, df: pd.DataFrame) -> Path:
    """A run folder as the sweep leaves it: results.parquet and spec.yaml, whose ``act_tuned``
    entry took a study's options (``tuned``, as the spec loader resolves ``options_from``)."""
    _write_run(run_dir, df)
    (run_dir / "spec.yaml").write_text(json.dumps({"grid": {"methods": [
        {"name": "act"},
        {"name": "act", "label": "act_tuned", "options_from": "results/tune_act-cpu/best.yaml",
         "tuned": {"study": "tune_act", "value": 0.32, "profile": "cpu", "trials": {"finished": 12},
                   "options": {"chunk_size": 50}}}]}}))
    return run_dir


def _tuned_rows(own_val: float | None, tuned_val: float | None) -> pd.DataFrame:
    """Table 1's ACT cell on Open Drawer at 10 demos from two sweep entries: the profile options
    (test 24%) and a study's (``act_tuned``, test 36%), each with its selection's validation score."""
    nan = float("nan")
    rows = [dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=m, task="open_drawer",
                 demos=10, variant="", seed=0, success=s, detector="", n_seeds_asked=1, split="test",
                 sim="pybullet", runner="act", val_score=nan if v is None else v)
            for m, s, v in (("act", 24.0, own_val), ("act_tuned", 36.0, tuned_val))]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("own_val, tuned_val, shown, why", [
    (20.0, 32.0, 36.0, "the options of Optuna study tune_act (sweep entry act_tuned), validation 32% against "
                       "the profile options' 20%"),
    (32.0, 20.0, 24.0, "the profile options, validation 32% against 20% with study tune_act's"),
    (28.0, 28.0, 24.0, "the profile options, validation 28% against 28% with study tune_act's"),
    (None, 32.0, 24.0, "can not be compared"),
])
def test_a_row_takes_a_study_s_options_only_where_they_beat_the_defaults_on_validation(
        own_val: float | None, tuned_val: float | None, shown: float, why: str, tmp_path: Path) -> None:
    """Table 1's ACT row shows the entry with the higher validation score (a tie or a missing score
    keeps the profile's options), never looks at test, drops the other entry, and its caption says
    which options were chosen on which scores."""
    from reports.options import choose_options
    run = _tuned_run(tmp_path / "run", _tuned_rows(own_val, tuned_val))
    cells = choose_options(aggregate(load_results(run)), labels=LABELS)
    act = cells[(cells["table"] == "sim-results") & (cells["task"] == "open_drawer")]
    assert list(act["method"]) == ["act"]                      # one row: the tuned entry is not placed twice
    assert float(act["mean"].iloc[0]) == shown
    assert why in act["options_choice"].iloc[0]
    result = build_report(load_results(run), tmp_path / "out", compile_latex=own_val == 20.0, labels=LABELS)
    assert not result["unplaced"]
    tex = _unwrap((tmp_path / "out" / "sim-results.tex").read_text()).replace("\\%", "%").replace("\\_", "_")
    assert f"Options chosen on validation, never on test: {LABELS['act']}, Open Drawer, 10 demos: " in tex
    assert why in tex
    if own_val == 20.0:                                        # one real LaTeX build of the sentence
        assert (tmp_path / "out" / "tables.pdf").stat().st_size > 0


def test_a_study_s_entry_without_the_method_s_own_cell_stays_unplaced(tmp_path: Path) -> None:
    """Nothing to beat: a tuned entry never fills a row whose own options were not measured."""
    from reports.options import choose_options
    df = _tuned_rows(20.0, 32.0)
    run = _tuned_run(tmp_path / "run", df[df["method"] == "act_tuned"])
    cells = choose_options(aggregate(load_results(run)), labels=LABELS)
    assert list(cells["method"]) == ["act_tuned"] and set(cells["options_choice"]) == {""}
