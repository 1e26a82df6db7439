"""The hyperparameter table is rendered from the methods' paper profiles in the code, and those
profiles hold exactly the paper's values."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harness.hparams import paper_hyperparameters
from reports.data import paper_hyperparameters as yaml_hyperparameters

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_code_paper_profiles_equal_the_papers_table():
    code, paper = paper_hyperparameters(), yaml_hyperparameters()
    assert set(code) == set(paper)
    for method, rows in paper.items():
        assert set(code[method]) == set(rows), method
        for k, v in rows.items():
            assert code[method][k] == pytest.approx(v), (method, k)


def test_report_renders_the_table_from_code(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, "-m", "harness", "report", "--paper", "--out", str(tmp_path), "--no-pdf"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    tex = next(p for p in tmp_path.iterdir() if "hparam" in p.name and p.suffix == ".tex").read_text()
    assert "3200" in tex and "0.75" in tex
