"""The dry run's wall time on a cluster shape (harness/sweep/wall.py), on a real plan of
sweeps/table1.yaml with rates set here: one CPU runs every stage one after another; a cluster
larger than the plan runs each cell's chain (demos, training, selection, test) at once; a rate
no record measured leaves the wall time unestimated; a shape that cannot hold a stage is refused."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harness.sweep.cost import Rates, stage_seconds
from harness.sweep.load import load_spec
from harness.sweep.plan import build_plan
from harness.sweep.wall import Shape, parse_shape, wall_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def plan(*overrides: str):
    return build_plan(load_spec(os.path.join(ROOT, "sweeps", "table1.yaml"), "smoke",
                                ["grid.tasks=[open_drawer]", *overrides]))


def rates(train_step_s: float = 2.0, episode_s: float = 3.0, demo_s: float = 5.0, methods=("act", "expert")) -> Rates:
    r = Rates()
    r.add(("demos", 32, "pybullet"), demo_s, 1)        # ACT's smoke image size
    for m in methods:
        r.add(("train", m, "smoke"), train_step_s, 1)
        r.add(("episode", m, "smoke"), episode_s, 1)
    return r


def test_one_cpu_runs_everything_in_turn_and_a_big_cluster_runs_each_chain_at_once():
    p = plan("grid.methods=[{name: act}, {name: expert}]", "grid.seeds=[0,1]")
    total = sum(s.seconds for s in stage_seconds(p, set(), rates()).values())
    one, missing = wall_seconds(p, set(), rates(), Shape(1, 1))
    assert missing == [] and one == pytest.approx(total)
    big, _ = wall_seconds(p, set(), rates(), Shape(64, 64))
    costs = stage_seconds(p, set(), rates())
    chains = []
    for c in p.runnable:
        demos = max((costs[d.id].seconds for d in c.demo_stages), default=0.0)
        train = max((costs[t.id].seconds for t in c.train_stages), default=0.0)
        n_select = 0.0
        if c.select_stage:
            from harness.sweep.cost import validation_evaluations
            n = validation_evaluations(c.strategy, c.config, c.policies) or 1
            n_select = costs[c.select_stage.id].seconds / n      # its evaluations (one shard each here) at once
        test = max(costs[s.id].seconds for t in c.test_stages for s in (t.shards or [t]))
        chains.append((demos if c.policies else 0.0) + train + n_select + test)
    assert big == pytest.approx(max(chains))
    assert one > wall_seconds(p, set(), rates(), Shape(2, 1))[0] > big


def test_an_unmeasured_rate_leaves_the_wall_time_unestimated_and_a_small_node_is_refused():
    p = plan("grid.methods=[{name: act}]")
    secs, missing = wall_seconds(p, set(), rates(methods=("expert",)), Shape(4, 4))
    assert secs is None and missing == ["evaluation act smoke", "train act smoke"]
    gpu = plan("grid.methods=[{name: act}]", "resources.train.gpus=1")
    with pytest.raises(ValueError, match=r"resources.train asks 1 CPUs, 1 GPUs: more than a node of 2 nodes of 4 CPUs has"):
        wall_seconds(gpu, set(), rates(), Shape(2, 4))
    assert wall_seconds(gpu, set(), rates(), Shape(2, 4, 1))[0] > 0
    assert parse_shape("8x16x1") == Shape(8, 16, 1) and parse_shape("2x4") == Shape(2, 4, 0)
    for bad in ("8", "0x4", "8x0", "8x16x1x2", "axb"):
        with pytest.raises(ValueError, match="NODESxCPUS"):
            parse_shape(bad)


@pytest.mark.integration
def test_the_dry_run_prints_the_wall_time_for_a_cluster_shape(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    cmd = [sys.executable, "-m", "harness", "sweep", "sweeps/table1.yaml", "--profile", "cpu", "--dry-run",
           "--out", str(tmp_path / "run")]
    r = subprocess.run([*cmd, "--cluster", "4x16"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith("wall time on 4 nodes of 16 CPUs: ")]
    bad = subprocess.run([*cmd, "--cluster", "4"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == \
        ["error: --cluster: '4' is not NODESxCPUS[xGPUS] (e.g. 8x16x1) with at least one node and CPU"]
