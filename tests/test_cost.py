"""`harness sweep --dry-run`'s cost estimate: rates measured from records, scaled by the plan's
demos, training steps and episodes, selections counted by the strategies themselves."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from harness import bench
from harness.sweep import cost
from harness.sweep.plan import build_plan
from harness.sweep.load import load_spec
from tests.test_harness_spec import ROOT


def test_validation_evaluations_are_the_strategies_own_counts():
    cfg = {"steps": 10, "checkpoint_every": 2}              # checkpoints at 2, 4, 6, 8, 10
    two = ("acting", "stabilizing")
    assert cost.validation_evaluations("coordinate", cfg, two) == 5 + 5 - 1   # the shared pair once
    assert cost.validation_evaluations("full_grid", cfg, two) == 25
    assert cost.validation_evaluations("best", cfg, ("policy",)) == 5
    assert cost.validation_evaluations("latest", cfg, two) == 0
    assert cost.validation_evaluations("best", {"steps": 7, "checkpoint_every": 3}, ("policy",)) == 3   # 3, 6, 7
    assert cost.validation_evaluations("best", {}, ("policy",)) is None      # a config that names no steps


def _spec(tmp_path):
    doc = {"name": "c", "profile": "cpu",
           "grid": {"tasks": ["open_drawer"], "demos": [4], "seeds": [0, 1],
                    "methods": [{"name": "act"}, {"name": "noop"}]},
           "evaluation": {"val_episodes": 3, "test_episodes": 5, "shard_episodes": 0},
           "resources": {"train": {"cpus": 2, "gpus": 0.5}}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def _records(d, rows):
    d.mkdir(parents=True)
    for i, r in enumerate(rows):
        (d / f"r{i}.json").write_text(json.dumps(r))


def test_estimate_scales_measured_rates_and_names_what_was_never_measured(tmp_path):
    plan = build_plan(load_spec(_spec(tmp_path)))
    act = next(c for c in plan.runnable if c.method == "act")
    steps, size = act.config["steps"], act.image_size
    _records(tmp_path / "records", [
        {"stage": "demos", "spec": {"image_size": size}, "demos_recorded": 10, "wall_s": 50.0},      # 5 s a demo
        {"stage": "demos", "spec": {"image_size": size, "sim": "sapien"}, "demos_recorded": 1, "wall_s": 99.0},  # not this sim
        {"stage": "train", "method": "act", "profile": "cpu", "config": {"steps": 1000}, "wall_s": 100.0},  # 0.1 s a step
        {"stage": "test", "method": "act", "profile": "cpu", "episodes": [{}] * 4, "wall_s": 8.0},   # 2 s an episode
        {"stage": "test", "method": "act", "profile": "cpu", "episodes": [{}] * 4, "wall_s": 99.0,
         "shards": ["x"]},                                                                        # merged: not a rate
    ])
    rates = cost.measured_rates([str(tmp_path / "records")])
    est = cost.estimate(plan, set(), rates)
    n_ckpt = len(cost._checkpoints(act.config))
    assert abs(est.cpu_h["demos"] - 4 * 5.0 / 3600) < 1e-9                     # one dataset, shared by the seeds
    assert abs(est.cpu_h["train"] - 2 * steps * 0.1 * 2 / 3600) < 1e-9          # two seeds, 2 CPUs each
    assert abs(est.gpu_h["train"] - 2 * steps * 0.1 * 0.5 / 3600) < 1e-9
    assert abs(est.cpu_h["select"] - 2 * n_ckpt * 3 * 2.0 / 3600) < 1e-9        # best: every checkpoint, 3 episodes
    assert abs(est.cpu_h["test"] - 2 * 5 * 2.0 / 3600) < 1e-9
    assert est.unmeasured == ["evaluation noop cpu"]
    done = {s.id for s in act.train_stages}
    assert cost.estimate(plan, done, rates).cpu_h["train"] < est.cpu_h["train"]   # done stages cost nothing
    # per stage (the sweep's ETA priors): a train stage's seconds, a test's, and the unmeasured noop's
    per = cost.stage_seconds(plan, set(), rates)
    assert all(per[s.id] == cost.StageCost("train", steps * 0.1, "train act cpu") for s in act.train_stages)
    assert all((per[t.id].kind, per[t.id].seconds) == ("test", 5 * 2.0) for t in act.test_stages)
    noop = next(c for c in plan.runnable if c.method == "noop")
    assert all(per[t.id].seconds is None for t in noop.test_stages)


def test_a_stopped_training_is_costed_at_the_steps_it_has_left(tmp_path):
    """A train stage that left a resume file in the run folder (methods/resume.py) resumes after
    that step, so the dry run and the ETA cost only its remaining steps."""
    from methods import resume as resuming
    plan = build_plan(load_spec(_spec(tmp_path)))
    seed0, seed1 = [c for c in plan.runnable if c.method == "act"]
    steps, (first,), (second,) = seed0.config["steps"], seed0.train_stages, seed1.train_stages
    _records(tmp_path / "records", [
        {"stage": "train", "method": "act", "profile": "cpu", "config": {"steps": 1000}, "wall_s": 100.0}])
    rates = cost.measured_rates([str(tmp_path / "records")])
    run = tmp_path / "run"
    resuming.save(str(run / "checkpoints" / first.id), "policy", steps // 4, config={}, states={}, generators={},
                  checkpoints=[], resumed_at=[])
    resumed = cost.resumed_steps(plan, set(), str(run))
    assert resumed == {first.id: steps // 4}
    per = cost.stage_seconds(plan, set(), rates, resumed)
    assert per[first.id].seconds == (steps - steps // 4) * 0.1
    assert per[second.id].seconds == steps * 0.1                    # the other seed's: nothing to resume
    assert cost.resumed_steps(plan, {first.id}, str(run)) == {}       # a done stage is not resumed


def test_a_rate_is_the_median_record_and_a_record_shared_by_runs_counts_once(tmp_path):
    """A rate is the median of its records' seconds per unit: one record measured on a loaded
    machine (here 90 s a demo against 5-7) does not set it. The same record (same stage id, the
    file name) in two committed runs is one measurement, not two."""
    loaded = {"stage": "demos", "spec": {"image_size": 64}, "demos_recorded": 10, "wall_s": 900.0}
    quiet = [{"stage": "demos", "spec": {"image_size": 64}, "demos_recorded": n, "wall_s": w}
             for n, w in ((10, 50.0), (100, 600.0))]                                      # 5 and 6 s a demo
    for run in ("a", "b", "c"):              # the loaded record copied into three run folders
        (tmp_path / run).mkdir()
        (tmp_path / run / "demos-x.json").write_text(json.dumps(loaded))
    for i, r in enumerate(quiet):
        (tmp_path / "a" / f"demos-q{i}.json").write_text(json.dumps(r))
    rates = cost.measured_rates([str(tmp_path / d) for d in ("a", "b", "c")])
    assert sorted(rates.samples[("demos", 64, "pybullet")]) == [(50.0, 10), (600.0, 100), (900.0, 10)]
    assert rates.per_unit(("demos", 64, "pybullet")) == 6.0                       # median of 90, 5, 6
    assert rates.per_unit(("demos", 128, "pybullet")) is None


@pytest.mark.integration
def test_dry_run_prints_the_estimate(tmp_path):
    r = subprocess.run([sys.executable, "-m", "harness", "sweep", _spec(tmp_path), "--dry-run", "--json",
                        "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    c = json.loads(r.stdout)["cost"]
    assert set(c) >= {"cpu_hours", "gpu_hours", "total_cpu_hours", "unmeasured"}


def test_profile_buckets_count_outermost_calls_once():
    """`harness bench profile`'s split: a bucket's seconds are its outermost calls' cumulative
    time (a recursive call is not counted twice); the rest is what no bucket holds. The profiler
    reads a clock the test moves by hand, so the seconds are exact whatever the machine's load."""
    import cProfile
    import pstats

    from harness import bench

    now = [0.0]

    def work(seconds):              # stands in for time spent: moves the profiler's clock
        now[0] += seconds

    def batch(n):                   # recursion: only the outer call counts
        if n:
            work(0.01)
            return batch(n - 1)
        work(0.05)

    def loop():
        batch(3)                    # 3 x 0.01 + 0.05 inside the bucket
        work(0.12)                  # outside it

    prof = cProfile.Profile(lambda: now[0])
    prof.runcall(loop)
    stats = pstats.Stats(prof)
    got = dict(bench._buckets(stats, (("batch", ("tests/test_cost.py", "batch")),), now[0]))
    assert now[0] == pytest.approx(0.2)
    assert got["batch"] == pytest.approx(0.08) and got["the rest"] == pytest.approx(0.12)


@pytest.mark.integration
@pytest.mark.parametrize("argv, needle", [(("--method", "perceiver"), "--method: unknown method 'perceiver'"),
                                           (("--method", "noop"), "--method: noop trains nothing"),
                                           ((), "--method: bench profile needs the method")])
def test_bench_profile_rejects_a_method_it_cannot_profile(argv, needle):
    r = subprocess.run([sys.executable, "-m", "harness", "bench", "profile", *argv], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and needle in r.stderr, r.stderr


def test_a_preset_without_records_of_its_own_is_costed_at_its_stand_ins_rate(tmp_path):
    """An ablation preset of VoxAct-B trains and evaluates the same network (its runner's
    ``rates_of``): until its own stages are measured it takes voxact_b's rates, and the estimate
    says so; once measured, its own rate wins. Bimanual PerActs subclasses VoxAct-B's runner with
    another network (100^3 voxels): no stand-in."""
    doc = {"name": "c", "profile": "cpu",
           "grid": {"tasks": ["open_drawer"], "demos": [4], "seeds": [0],
                    "methods": [{"name": "voxact_b_wo_vlm"}]},
           "evaluation": {"val_episodes": 3, "test_episodes": 5, "shard_episodes": 0}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    plan = build_plan(load_spec(str(p)))
    (cell,) = plan.runnable
    assert cost.stand_in("voxact_b_wo_vlm") == "voxact_b" and cost.stand_in("voxact_b") is None
    assert cost.stand_in("bimanual_peracts") is None and cost.stand_in("no_such_method") is None
    parent = [{"stage": "train", "method": "voxact_b", "profile": "cpu", "config": {"steps": 100}, "wall_s": 20.0},
              {"stage": "test", "method": "voxact_b", "profile": "cpu", "episodes": [{}] * 2, "wall_s": 6.0}]
    _records(tmp_path / "r1", parent)
    est = cost.estimate(plan, set(), cost.measured_rates([str(tmp_path / "r1")]))
    per = cost.stage_seconds(plan, set(), cost.measured_rates([str(tmp_path / "r1")]))
    assert {st.stand_in for st in per.values()} == {None, "voxact_b"}     # demos: no stand-in; the rest voxact_b's
    steps = cell.config["steps"]
    assert abs(est.cpu_h["train"] - 2 * steps * 0.2 / 3600) < 1e-9           # two policies at 0.2 s a step
    assert abs(est.cpu_h["test"] - 5 * 3.0 / 3600) < 1e-9
    assert est.unmeasured == ["demos at 128 px on pybullet"]                 # no demos record here
    assert est.borrowed == ["evaluation voxact_b_wo_vlm cpu (voxact_b's rate)", "train voxact_b_wo_vlm cpu (voxact_b's rate)"]
    assert "at a stand-in's rate (the runner's rates_of): evaluation voxact_b_wo_vlm cpu (voxact_b's rate)" in est.text()
    own = parent + [{"stage": "train", "method": "voxact_b_wo_vlm", "profile": "cpu", "config": {"steps": 100},
                     "wall_s": 40.0}]
    _records(tmp_path / "r2", own)
    est = cost.estimate(plan, set(), cost.measured_rates([str(tmp_path / "r2")]))
    assert abs(est.cpu_h["train"] - 2 * steps * 0.4 / 3600) < 1e-9
    assert est.borrowed == ["evaluation voxact_b_wo_vlm cpu (voxact_b's rate)"]
    # with nothing measured, the preset is unmeasured, as any method
    est = cost.estimate(plan, set(), cost.Rates())
    assert est.borrowed == [] and est.unmeasured == ["demos at 128 px on pybullet", "evaluation voxact_b_wo_vlm cpu",
                                                     "train voxact_b_wo_vlm cpu"]


@pytest.mark.integration
def test_a_bench_train_row_runs_the_methods_own_benchmark_in_a_fresh_process():
    """``bench train`` rows come from the runners (``Runner.bench_rows``) and run the runner's
    ``bench_train`` in a subprocess: the harness names no method."""
    rows = dict((r.label, (m, r)) for m, r in bench.method_bench_rows("train"))
    assert {"VoxAct-B cpu (50^3)", "ACT cpu", "Bimanual PerActs paper (100^3) [reference]"} <= set(rows)
    method, row = rows["ACT cpu"]
    got = bench._row_in_subprocess(method, {"profile": "smoke", "iterations": 1, "cameras": 1,
                                            "overrides": {"num_threads": 1}})
    assert got["method"] == "act" and got["iterations_per_s"] > 0, got
