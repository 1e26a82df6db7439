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


def _expert_run(tmp_path, *, test_episodes: int) -> tuple[str, str]:
    """A fresh run folder of the scripted expert on Open Drawer (no training, no validation): the
    folder and its test record's path."""
    run_dir = str(tmp_path / "run")
    doc = {"name": "repro", "output": run_dir,
           "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0], "variations": [{"cameras": ["front"]}],
                    "methods": [{"name": "expert"}]},
           "evaluation": {"val_episodes": 0, "test_episodes": test_episodes, "image_size": 16, "shard_episodes": 0}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    r = subprocess.run([sys.executable, "-m", "harness", "sweep", str(tmp_path / "s.yaml"), "--num-cpus", "2",
                        "--no-progress"], cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled"),
                       capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-3000:]
    (name,) = [f for f in os.listdir(os.path.join(run_dir, "records")) if f.startswith("test-")]
    return run_dir, os.path.join(run_dir, "records", name)


def test_a_committed_cell_reproduces_record_for_record(tmp_path):
    r = reproduce(COMMITTED, "--cell", CELL, "--out", str(tmp_path / "scratch"))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "reproduce: 6 of 6 records the same" in r.stdout, r.stdout
    assert r.stdout.count(": same") == 6


def test_a_changed_record_is_named_with_its_first_difference(tmp_path):
    run_dir, path = _expert_run(tmp_path, test_episodes=2)
    name = os.path.basename(path)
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


def test_mcnemar_exact_counts_the_uneven_splits_of_the_discordant_episodes():
    from harness.reproduce import mcnemar_exact
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(1, 1) == 1.0 and mcnemar_exact(0, 1) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64) and mcnemar_exact(6, 0) == mcnemar_exact(0, 6)
    assert mcnemar_exact(2, 8) == pytest.approx(2 * (1 + 10 + 45) / 1024)


def test_judged_by_statistics_a_cell_whose_records_differ_is_consistent_or_not_by_its_test_episodes(tmp_path):
    """Another machine's kernels give other floats, so a trained cell may not come back record for
    record; ``--judge statistics`` pairs the test episodes by seed and says whether the rerun's
    outcomes are consistent with the record's (McNemar's exact test), naming both sides' machines."""
    run_dir, path = _expert_run(tmp_path, test_episodes=6)
    name = os.path.basename(path)
    rec = json.load(open(path))
    assert [e["success"] for e in rec["episodes"]] == [True] * 6       # the expert wins every layout
    cell = "expert/open_drawer/d1/s0"

    def judged(lost_in_record: int, out: str, *extra: str) -> subprocess.CompletedProcess:
        changed = json.loads(json.dumps(rec))
        for e in changed["episodes"][:lost_in_record]:
            e["success"] = False
        json.dump(changed, open(path, "w"))
        return reproduce(run_dir, "--cell", cell, "--out", str(tmp_path / out), "--judge", "statistics", *extra)

    one = judged(1, "one")
    assert one.returncode == 0, one.stdout[-2000:] + one.stderr[-3000:]
    assert "judged by statistics, not record for record (1 records differ): the test outcomes are consistent" in one.stdout
    assert (f"{name[:-5]}: 6/6 in the rerun, 5/6 in the record; 1 episodes differ (0 lost, 1 won), "
            "McNemar exact p = 1.000: consistent at 5%") in one.stdout
    assert "machines of the record: " in one.stdout and "machines of the rerun: " in one.stdout
    six = judged(6, "six")
    assert six.returncode == 1 and "McNemar exact p = 0.031: not consistent at 5%" in six.stdout, six.stdout[-2000:]
    lenient = judged(6, "lenient", "--alpha", "0.01")
    assert lenient.returncode == 0 and "p = 0.031: consistent at 1%" in lenient.stdout, lenient.stdout[-2000:]
    bad = reproduce(run_dir, "--cell", cell, "--out", str(tmp_path / "bad"), "--alpha", "1.5")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1] == "error: --alpha: 1.5 is not between 0 and 1"
    assert not (tmp_path / "bad").exists()


def test_a_machine_is_described_by_what_moves_its_floats():
    from harness.reproduce import describe_machine
    m = {"cpu": "AMD EPYC", "cpu_flags": ["avx2", "fma"], "torch_cpu_capability": "AVX2", "torch_threads": 1,
         "kernel_pins": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}}
    assert describe_machine(m) == "AMD EPYC (avx2,fma; kernels AVX2, pins AVX2; 1 torch threads)"
    assert describe_machine({**m, "kernel_pins": dict.fromkeys(m["kernel_pins"])}).endswith("pins none; 1 torch threads)")
    assert describe_machine(None) == "not recorded"
