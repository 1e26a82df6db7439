"""The hyperparameter table is rendered from the methods' paper profiles in the code, and those
profiles hold exactly the paper's values; a run's report sets beside them the values its results
ran with, read from their records, and tuned values only where results used them."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harness.hparams import paper_hyperparameters
from reports.published import paper_hyperparameters as yaml_hyperparameters

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_code_paper_profiles_equal_the_papers_table():
    code, paper = paper_hyperparameters(), yaml_hyperparameters()
    assert set(code) == set(paper)
    for method, rows in paper.items():
        assert set(code[method]) == set(rows), method
        for k, v in rows.items():
            assert code[method][k] == pytest.approx(v), (method, k)


@pytest.mark.integration
def test_report_renders_the_table_from_code(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, "-m", "harness", "report", "--paper", "--out", str(tmp_path), "--no-pdf"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    tex = next(p for p in tmp_path.iterdir() if "hparam" in p.name and p.suffix == ".tex").read_text()
    assert "3200" in tex and "0.75" in tex


def _hparam_table(tex: str) -> tuple[list[list[str]], dict[str, list[str]]]:
    """The header rows and the body (parameter -> values) of the hyperparameter table."""
    tab = tex[tex.index(r"\begin{tabular}"):tex.index(r"\end{tabular}")]
    head, body = tab.split(r"\midrule")
    def cells(line):
        return [c.strip() for c in line.split("&")]
    head = "\n".join(ln for ln in head.splitlines() if not ln.strip().startswith(r"\cmidrule"))
    header = [cells(ln) for ln in head.split(r"\toprule")[1].split(r"\\") if "&" in ln]
    rows = {c[0]: c[1:] for c in (cells(ln) for ln in body.split(r"\bottomrule")[0].split(r"\\")) if len(c) > 1}
    return header, rows


@pytest.mark.integration
def test_the_table_of_a_cpu_run_shows_the_cpu_profile_beside_the_paper_s_and_no_tuned_values(tmp_path):
    """Table 1's ACT ran at the cpu profile: the table sets the values of its records' resolved
    configuration (hidden 128, 2/3 layers, lr 1e-4) beside the paper's, and no tuned values,
    although results/tune_act-cpu holds a study's best options: Table 1 never used them."""
    import json
    from harness.hparams import hyperparameter_fields
    from reports.build import build_report
    from reports.results import load_runs
    from reports.hparam_table import HPARAM_LABELS, format_hparam
    out = tmp_path / "out"
    df, _, _ = load_runs([os.path.join(ROOT, "results", "table1-cpu")])   # what `harness report` passes:
    build_report(df, out, hparams=paper_hyperparameters(), hparam_fields=hyperparameter_fields(), compile_latex=False)
    tex = (out / "hparam_combined.tex").read_text()
    header, rows = _hparam_table(tex)
    assert header[-1] == ["Hyperparameter", "paper", "cpu", "paper", "cpu"]
    assert "ACT" in header[0][1] and "Diffusion Policy" in header[0][2] and "tuned" not in tex
    import glob
    tests = [json.load(open(f)) for f in sorted(glob.glob(os.path.join(ROOT, "results", "table1-cpu", "records", "test-*.json")))]
    record = next(r for r in tests if r["method"] == "act")      # any of its ACT test records
    assert record["method"] == "act" and record["profile"] == "cpu"
    fields, paper = hyperparameter_fields()["act"], paper_hyperparameters()["act"]
    for key, field in fields.items():
        assert rows[HPARAM_LABELS[key]][:2] == [format_hparam(paper[key]), format_hparam(record["config"][field])], key
    assert rows["hidden dimension"][:2] == ["512", "128"] and rows[r"\# encoder layers"][:2] == ["4", "2"]
    assert rows[r"\# decoder layers"][:2] == ["7", "3"] and rows["learning rate"][:2] == ["3e-5", "1e-4"]
    assert "ACT cpu: the ACT cells of the main results table" in tex


@pytest.mark.integration
def test_tuned_values_only_for_the_results_that_ran_with_them(tmp_path):
    """results/tuned_act-cpu: the sweep entry act_tuned took a study's best options (options_from);
    its column shows the values its records ran with, named by the study, beside the cpu
    profile's column of the plain ACT entry and the paper's."""
    import json
    import yaml
    from harness.cli import main as harness_main
    run = os.path.join(ROOT, "results", "tuned_act-cpu")
    out = tmp_path / "out"
    assert harness_main(["report", run, "--no-pdf", "--out", str(out)]) == 0
    tex = (out / "hparam_combined.tex").read_text()
    header, rows = _hparam_table(tex)
    assert header[-1] == ["Hyperparameter", "paper", "cpu", "cpu, tuned"]      # no Diffusion Policy results here
    best = yaml.safe_load(open(os.path.join(ROOT, "results", "tune_act-cpu", "best.yaml")))
    from reports.hparam_table import format_hparam
    assert rows["learning rate"] == ["3e-5", "1e-4", format_hparam(best["options"]["lr"])]
    assert rows["beta"] == ["10", "10", format_hparam(best["options"]["kl_weight"])]
    assert "tune\\_act.cpu" in tex and "act\\_tuned" in tex
    # the records behind the tuned column ran with those options
    import pandas as pd
    df = pd.read_parquet(os.path.join(run, "results", "results.parquet"))
    rid = df.loc[df["method"] == "act_tuned", "record"].iloc[0]
    cfg = json.load(open(os.path.join(run, "records", f"{rid}.json")))["config"]
    assert cfg["lr"] == best["options"]["lr"] and cfg["kl_weight"] == best["options"]["kl_weight"]
