"""``harness reproduce``: a committed cell rerun from nothing gives its committed records; a record
changed by hand is named with its first difference; bad input is one line, exit 2."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import yaml

from tests.waits import SWEEP_TIMEOUT_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the cheapest committed cell: No-op on Open Drawer (tasks v4), 25 test episodes in 5 shards
COMMITTED, CELL = os.path.join(ROOT, "results", "table1_v4-cpu"), "noop/open_drawer/d10/s0"


def reproduce(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness", "reproduce", *args, "--num-cpus", "2", "--no-progress"],
                          cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled"),
                          capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)


def test_a_committed_cell_reproduces_record_for_record(tmp_path):
    r = reproduce(COMMITTED, "--cell", CELL, "--out", str(tmp_path / "scratch"))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "reproduce: 6 of 6 records the same" in r.stdout, r.stdout
    assert r.stdout.count(": same") == 6


def test_a_changed_record_is_named_with_its_first_difference(tmp_path):
    run_dir = str(tmp_path / "run")
    doc = {"name": "repro", "output": run_dir,
           "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0], "variations": [{"cameras": ["front"]}],
                    "methods": [{"name": "expert"}]},
           "evaluation": {"val_episodes": 0, "test_episodes": 2, "image_size": 16, "shard_episodes": 0}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    r = subprocess.run([sys.executable, "-m", "harness", "sweep", str(tmp_path / "s.yaml"), "--num-cpus", "2",
                        "--no-progress"], cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled"),
                       capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-3000:]
    (name,) = [f for f in os.listdir(os.path.join(run_dir, "records")) if f.startswith("test-")]
    path = os.path.join(run_dir, "records", name)
    rec = json.load(open(path))
    rec["episodes"][1]["steps"] += 1                     # a record that no rerun gives
    json.dump(rec, open(path, "w"))
    r = reproduce(run_dir, "--cell", "expert/open_drawer/d1/s0", "--out", str(tmp_path / "scratch"))
    assert r.returncode == 1, r.stdout[-2000:] + r.stderr[-3000:]
    line = next(ln for ln in r.stdout.splitlines() if name[:-5] in ln)
    assert "differs at episodes.1.steps: " in line and "in the rerun" in line, line
    assert "reproduce: 0 of 1 records the same, 1 differ or are missing" in r.stdout

    again = reproduce(run_dir, "--cell", "expert/open_drawer/d1/s0", "--out", str(tmp_path / "scratch"))
    assert again.returncode == 2 and "--out: " in again.stderr and "already holds records" in again.stderr
    bad = reproduce(run_dir, "--cell", "nosuch/cell", "--out", str(tmp_path / "other"))
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("error: --cell: 'nosuch/cell' is not a cell")
    shutil.rmtree(tmp_path / "scratch")
