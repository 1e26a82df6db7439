"""Tests of the reports package: the paper's tables rebuilt exactly, the results-store path,
bad input, the display options, and the figures."""
from __future__ import annotations

import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from reports.build import TABLE_ORDER, build_report
from reports.cli import main
from reports.data import (
    REPORT_SCHEMA_VERSION,
    ReportInputError,
    aggregate,
    default_paper_path,
    default_paper_tex_path,
    load_paper,
    load_results,
    paper_hyperparameters,
    read_paper_yaml,
)
from reports.figures import plot_checkpoint_curves, plot_success_vs_alpha, plot_success_vs_demos

PAPER_TABLES = ("sim-results", "abl-results", "multi-task-results", "hparam_combined",
                "ablation_act_diffusion")
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


# ----------------------------------------------------------------------------- LaTeX parsing

def _unwrap(text: str) -> str:
    text = text.replace(r"\method", "VoxAct-B").replace(r"\xspace", "")
    text = re.sub(r"\\rowcolor\{[^{}]*\}", "", text)
    text = re.sub(r"\$\^\{[^{}]*\}\$", "", text)          # footnote markers
    prev = None
    while prev != text:
        prev = text
        text = re.sub(r"\\(?:rebut|textbf)\{([^{}]*)\}", r"\1", text)
        text = re.sub(r"\\multicolumn\{\d+\}\{[^{}]*\}\{([^{}]*)\}", r"\1", text)
    return " ".join(text.split())


def _tabular(tex: str) -> str:
    start = tex.index(r"\begin{tabular}")
    return tex[start:tex.index(r"\end{tabular}", start)]


def _paper_tabular(paper_tex: str, label: str) -> str:
    at = paper_tex.index(rf"\label{{tab:{label}}}")
    return _tabular(paper_tex[paper_tex.rindex(r"\begin{tabular}", 0, at):])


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

def test_paper_mode_reproduces_the_paper_tables(paper_report: tuple[Path, int, str]) -> None:
    out, rc, _ = paper_report
    assert rc == 0
    paper_tex = default_paper_tex_path().read_text()
    for label in PAPER_TABLES:
        ours = _parse(_tabular((out / f"{label}.tex").read_text()))
        paper = _parse(_paper_tabular(paper_tex, label))
        assert ours["header"] == paper["header"], label
        assert ours["spans"] == paper["spans"], label
        assert ours["cmidrules"] == paper["cmidrules"], label
        assert ours["body"] == paper["body"], label          # row labels, order and numbers
        assert ours["bold"] == paper["bold"], label
        assert ours["shaded"] == paper["shaded"], label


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

def test_latex_compiles_with_expected_pages(paper_report: tuple[Path, int, str]) -> None:
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is not installed (CI is set): apt-get install texlive-latex-base "
                        "texlive-latex-recommended poppler-utils")
        pytest.skip("pdflatex not installed")
    out, rc, stdout = paper_report
    assert rc == 0
    assert (out / "tables.pdf").is_file()
    assert f"({len(TABLE_ORDER)} pages" in stdout
    if shutil.which("pdftoppm") is None and IN_CI:
        pytest.fail("pdftoppm is not installed (CI is set): apt-get install poppler-utils")
    if shutil.which("pdftoppm") is not None:
        assert sorted(p.name for p in out.glob("tables-p*.png")) == sorted(
            f"tables-p{i}.png" for i in range(1, len(TABLE_ORDER) + 1))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no temp files left
    assert (out / "figures" / "success_vs_demos.png").is_file()


# ----------------------------------------------------------------------------- (3) results store

def test_results_store_renders_dashes_and_markers(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run", _synthetic_results())
    df = load_results(run)
    assert set(df["method"]) == {"voxact_b", "act", "voxact_b_typo"}
    result = build_report(df, tmp_path / "out", compile_latex=False)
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
    assert r"\ddagger" in grid["ACT w/Transformers"][0] and r"\dagger}" not in grid["ACT w/Transformers"][0]
    assert r"\dagger}" in grid["VoxAct-B (ours)"][2]
    assert "$^{" not in grid["VoxAct-B (ours)"][0]
    assert parsed["bold"][labels.index("VoxAct-B (ours)")][1]          # [0] is the label
    assert "stand-in detector" in tex and "fewer training seeds" in tex
    assert "mean over 3 training seeds" in tex and "reproduced by this benchmark" in tex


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
    assert rf"\textbf{{40.0}} {{\scriptsize({p:.1f}, ${40.0 - p:+.1f}$)}}" in tex
    p100 = paper[("sim-results", "voxact_b", "open_jar", 100, "")]
    assert rf"- {{\scriptsize({p100:.1f})}}" in tex                     # not run, paper's value
    assert r"- {\scriptsize(-)}" in tex                                   # PerActs 100: neither
    assert "the paper's value and the difference" in tex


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
    result = build_report(load_paper(), tmp_path, hparams=hp, compile_latex=False)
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


def test_default_paper_path_is_beside_the_repo() -> None:
    path = default_paper_path()
    assert path.is_file() and path.parts[-3:] == ("shared", "paper", "published_results.yaml")


def test_pdf_compiles_into_a_relative_out_dir(tmp_path, monkeypatch):
    """pdflatex runs inside the output folder: a relative --out (as `make run` passes) must work."""
    if shutil.which("pdflatex") is None:
        if IN_CI:
            pytest.fail("pdflatex is missing in CI")
        pytest.skip("pdflatex not installed")
    monkeypatch.chdir(tmp_path)
    assert main(["--paper", "--out", "rel/report"]) == 0
    assert (tmp_path / "rel" / "report" / "tables.pdf").is_file()


def test_cells_from_several_commits_or_a_dirty_tree_are_marked(tmp_path: Path, capsys) -> None:
    rows = []
    for method, task, commits, dirty in (("voxact_b", "open_jar", ["a" * 40, "b" * 40], False),
                                         ("voxact_b", "open_drawer", ["a" * 40] * 2, True),
                                         ("act", "open_jar", ["a" * 40] * 2, False)):
        for seed, c in enumerate(commits):
            rows.append(dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=method, task=task,
                             demos=10, variant="", seed=seed, success=50.0, detector="", n_seeds_asked=2,
                             split="test", git_commit=c, git_commits=c, git_dirty=dirty))
    run = _write_run(tmp_path / "run", pd.DataFrame(rows))
    assert main([str(run), "--no-pdf", "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    warn = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 2, err
    assert any("voxact_b/open_jar/d10: records from 2 commits" in ln for ln in warn)
    assert any("voxact_b/open_drawer/d10: records from a tree with uncommitted changes" in ln for ln in warn)
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    parsed = _parse(_tabular(tex))
    labels = [r[0] for r in parsed["body"]]
    grid = {lab: row[1:] for lab, row in zip(labels, parsed["raw"], strict=True)}
    assert r"\S" in grid["VoxAct-B (ours)"][0] and r"\S" in grid["VoxAct-B (ours)"][2]
    assert "$^{" not in grid["ACT w/Transformers"][0]
    assert "more than one commit" in tex


def test_results_without_provenance_columns_are_not_marked(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run", _synthetic_results())
    agg = aggregate(load_results(run))
    assert not agg["mixed_provenance"].any()
