"""A sweep never waits forever on a hung stage: an evaluation episode past its time limit ends as
``timeout``, and a worker stage that shows no progress for ``stall_s`` is cancelled and retried
like a dead worker, then failed with that cause while the sweep ends. Real local Ray, the real
simulator; the hang is a runner that sleeps in its episodes (tests/harness_helpers.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
import yaml

from tests.waits import SWEEP_TIMEOUT_S

pytestmark = [pytest.mark.integration]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SLOW = "tests.harness_helpers:SlowNoopRunner"


def sweep(tmp_path, doc: dict) -> subprocess.CompletedProcess:
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    return subprocess.run([sys.executable, "-m", "harness", "sweep", str(p), "--num-cpus", "2", "--no-progress"],
                          cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled"),
                          capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)


def doc(out: str, sleep: float, **top) -> dict:
    return {"name": "hang", "output": out, "retries": 1,
            "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0], "variations": [{"cameras": ["front"]}],
                     "methods": [{"name": SLOW, "label": "slow", "options": {"episode_sleep": sleep}}]},
            "evaluation": {"val_episodes": 0, "test_episodes": 2, "image_size": 16, "shard_episodes": 0}, **top}


def test_an_episode_past_its_time_limit_ends_as_timeout(tmp_path):
    out = str(tmp_path / "run")
    d = doc(out, sleep=600, stall_s=None)
    d["evaluation"]["episode_timeout_s"] = 1.5
    t = time.time()
    r = sweep(tmp_path, d)
    assert r.returncode == 0, r.stderr[-3000:]
    assert time.time() - t < 300
    (test,) = [json.load(open(os.path.join(out, "records", f))) for f in os.listdir(os.path.join(out, "records"))
               if f.startswith("test-")]
    assert [e["failure"] for e in test["episodes"]] == ["timeout", "timeout"] and test["failures"] == {"timeout": 2}
    assert 3.0 <= test["wall_s"] < 120           # two episodes of 1.5 s each, not of 600 s


def test_a_stage_without_progress_is_cancelled_retried_and_failed_with_that_cause(tmp_path):
    out = str(tmp_path / "run")
    d = doc(out, sleep=600, stall_s=3)
    d["evaluation"]["episode_timeout_s"] = None
    t = time.time()
    r = sweep(tmp_path, d)
    took = time.time() - t
    assert r.returncode == 1, r.stderr[-3000:]
    assert took < 300, took                          # not the 1,200 s the two episodes would sleep
    (failure,) = [json.load(open(os.path.join(out, "failures", f))) for f in os.listdir(os.path.join(out, "failures"))]
    assert failure["stage"] == "test" and failure["attempts"] == 2
    assert failure["error"].startswith("worker stalled 2 times (1 retries): attempt 2: stalled: no progress for ")
    assert all("stalled: no progress for" in e and e.endswith("(stall_s 3), cancelled") for e in failure["errors"])
    assert "worker stalled 2 times" in r.stdout + r.stderr
