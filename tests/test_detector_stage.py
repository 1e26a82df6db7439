"""A sweep's detector stage: a learned detector (``learned`` / ``learned_box`` with no
``learned_path``) trained once per task and training spec, content-addressed, shared by every
cell that names it, recorded, priced by ``--dry-run``, and loaded by the evaluations that read
it; the training a test-time detector leaves alone is the sim_mask cell's own."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import yaml

from harness.cli.errors import InputError
from harness.sweep.load import load_spec
from harness.sweep.plan import build_plan
from tests.waits import SWEEP_TIMEOUT_S

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = {"episodes": 1, "every": 1000, "steps": 20, "width": 8, "batch_size": 4}


def doc(methods=None, tasks=("open_jar",)) -> dict:
    return {"name": "det", "grid": {"tasks": list(tasks), "demos": [2], "seeds": [0], "methods": methods or [
        {"name": "voxact_b"},
        {"name": "voxact_b", "label": "voxact_b_learned",
         "options": {"test_detector": "learned", "test_detector_config": {"train": TINY}}},
        {"name": "voxposer", "options": {"detector": "learned", "detector_config": {"train": TINY}}}]},
        "evaluation": {"val_episodes": 1, "test_episodes": 2, "image_size": 96, "max_steps": 40}}


def plan_of(tmp_path, d: dict, profile: str = "smoke"):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    return build_plan(load_spec(str(p), profile, []))


def cells(plan) -> dict:
    return {c.label: c for c in plan.cells}


def test_one_detector_stage_per_task_and_spec_shared_by_the_cells_naming_it(tmp_path):
    c = cells(plan_of(tmp_path, doc()))
    assert c["voxact_b"].detector_stages == ()
    (a,), (b,) = c["voxact_b_learned"].detector_stages, c["voxposer"].detector_stages
    assert a.id == b.id and a.id.startswith("detector-") and a.task == "open_jar" and not a.training
    assert (a.spec["episodes"], a.spec["steps"], a.spec["sim"], a.spec["image_size"]) == (1, 20, "pybullet", 96)
    # a test-time detector leaves the trainings alone: the sim_mask cell's train stages, its own selection
    assert [t.id for t in c["voxact_b_learned"].train_stages] == [t.id for t in c["voxact_b"].train_stages]
    assert c["voxact_b_learned"].select_stage.id != c["voxact_b"].select_stage.id
    assert c["voxact_b_learned"].eval_context["detectors"] == [a.id] and "detectors" not in c["voxact_b"].eval_context
    # another spec, another task: another stage; the plan lists the kind in a cell's order
    d = doc([{"name": "voxposer", "options": {"detector": "learned", "detector_config": {"train": {**TINY, "steps": 21}}}}],
            tasks=("open_jar", "open_drawer"))
    other = [s for cell in plan_of(tmp_path, d).cells for s in cell.detector_stages]
    assert sorted(s.task for s in other) == ["open_drawer", "open_jar"] and a.id not in {s.id for s in other}
    stages = plan_of(tmp_path, doc()).stages()
    assert stages[a.id] == {"kind": "detector", "cells": ["voxact_b_learned/open_jar/d2/s0", "voxposer/open_jar/d2/s0"]}


def test_a_new_appearances_cell_trains_its_detector_on_every_appearance(tmp_path):
    d = doc([{"name": "voxposer", "options": {"detector": "learned", "detector_config": {"train": TINY}}}],
            tasks=("open_drawer",))
    plain = plan_of(tmp_path, d).cells[0].detector_stages[0]
    d["grid"]["variations"] = [{"name": "new_appearance", "appearance": "random"}]
    (new,) = plan_of(tmp_path, d).cells[0].detector_stages
    assert plain.spec["appearance"] is None and new.spec["appearance"] == "random" and new.id != plain.id


def test_the_detector_code_version_is_part_of_its_id(tmp_path, monkeypatch):
    import methods.perception.learned as learned
    before = cells(plan_of(tmp_path, doc()))["voxposer"].detector_stages[0].id
    monkeypatch.setattr(learned, "VERSION", learned.VERSION + 1)
    assert cells(plan_of(tmp_path, doc()))["voxposer"].detector_stages[0].id != before


def test_a_training_that_reads_the_detector_waits_for_it(tmp_path):
    d = doc([{"name": "voxact_b", "options": {"detector": "learned", "detector_config": {"train": TINY}, "auto_alpha": True}}])
    c = cells(plan_of(tmp_path, d))["voxact_b"]
    (det,) = c.detector_stages
    assert det.training and det.slots == ("detector",)
    plain = cells(plan_of(tmp_path, doc([{"name": "voxact_b", "options": {"auto_alpha": True}}])))["voxact_b"]
    assert {t.id for t in c.train_stages}.isdisjoint(t.id for t in plain.train_stages)
    d["grid"]["tasks"] = [["open_jar", "open_drawer"]]
    with pytest.raises(InputError, match="detector learned: a training on several tasks cannot read one learned detector"):
        plan_of(tmp_path, d)


@pytest.mark.parametrize("train,why", [({"nope": 1}, "test_detector_config.train.nope: not a training field"),
                                       ({"steps": 0}, "test_detector_config.train.steps: must be positive")])
def test_a_bad_train_entry_is_one_line_naming_it(tmp_path, train, why):
    d = doc([{"name": "voxact_b", "options": {"test_detector": "learned", "test_detector_config": {"train": train}}}])
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "harness", "sweep", str(p), "--profile", "smoke", "--dry-run",
                        "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=ROOT))
    assert r.returncode == 2 and why in r.stderr and "grid.methods[0].options" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_the_dry_run_prices_it_from_committed_detector_trainings(tmp_path):
    """The detector trainings committed under results/ (results/detection-cpu: 20 episodes, 1,000
    steps at 128 px) price the default spec; a spec no record measured is named unmeasured."""
    from harness.sweep import cost
    rates = cost.measured_rates(cost.record_dirs(None))
    d = doc([{"name": "voxposer", "options": {"detector": "learned"}}])
    plan = plan_of(tmp_path, d, "cpu")             # 128 px
    (det,) = plan.cells[0].detector_stages
    got = cost.stage_seconds(plan, set(), rates)[det.id]
    assert det.spec["image_size"] == 128, got.what
    render = rates.per_unit(("detector_render", "pybullet", 128))
    step = rates.per_unit(("detector_step", 128, 2, 16, 8))
    assert got.kind == "detector" and render and step and got.seconds == pytest.approx(20 * render + 1000 * step)
    assert 60 < got.seconds < 3600           # minutes, as the committed trainings took
    odd = plan_of(tmp_path, doc([{"name": "voxposer", "options": {"detector": "learned", "detector_config": {"train": {"width": 12}}}}]))
    est = cost.estimate(odd, set(), rates)
    assert any(w.startswith("learned detector at 96 px on pybullet (factor 2, width 12") for w in est.unmeasured)


@pytest.mark.integration
@pytest.mark.slow
def test_a_sweep_trains_it_once_and_its_evaluations_load_it(tmp_path):
    """On real Ray: VoxPoser and VoxPoser w/o SAM-style boxes (learned_box) on one trained
    detector; the record names the file's digest, the test records name its training; a rerun
    reuses everything; a run folder without the file trains it again to the same bytes."""
    d = doc([{"name": "voxposer", "options": {"detector": "learned", "detector_config": {"train": TINY}}},
             {"name": "voxposer", "label": "voxposer_box",
              "options": {"detector": "learned_box", "detector_config": {"train": TINY}}}])
    d["grid"]["tasks"] = ["open_drawer"]
    out = tmp_path / "run"
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    cmd = [sys.executable, "-m", "harness", "sweep", str(p), "--profile", "smoke", "--num-cpus", "2", "--no-progress",
           "--json", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled")
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-3000:]
    recs = {f[:-5]: json.load(open(out / "records" / f)) for f in os.listdir(out / "records")}
    (det,) = [v for k, v in recs.items() if k.startswith("detector-")]
    assert det["stage"] == "detector" and det["training"]["images"] == 3 and det["trained_steps"] == 20
    assert det["render_s"] > 0 and det["train_s"] > 0
    from harness.kernels import PINS, _has_avx2
    if _has_avx2() and not any(k in os.environ for k in PINS):   # the worker ran at the CLI's kernel level
        assert det["machine"]["kernel_pins"] == PINS and det["machine"]["torch_cpu_capability"] == "AVX2"
    from harness.sweep import cost                       # the record prices the next dry run of its spec
    rates = cost.measured_rates([str(out / "records")])
    assert rates.per_unit(("detector_step", 96, 2, 8, 4)) > 0 and rates.per_unit(("detector_render", "pybullet", 96)) > 0
    assert det["sha256"] and (out / det["path"]).is_file() and det["code_versions"]["detector"] >= 1
    tests = [v for k, v in recs.items() if k.startswith("test-")]
    assert sorted(t["tags"]["detector"] for t in tests) == ["learned", "learned_box"]
    for t in tests:
        assert t["tags"]["detector_training"]["images"] == 3 and len(t["episodes"]) == 2
        assert "learned_path" not in json.dumps(t["config"])    # the run folder's file is not a config value
    again = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    assert again.returncode == 0 and json.loads(again.stdout)["stages_run"] == 0, again.stderr[-2000:]
    # the detector's file gone, and the tests to redo: the detector trains again, to the same bytes
    shutil.rmtree(out / os.path.dirname(det["path"]))
    for k in [k for k in recs if k.startswith("test-")]:
        os.remove(out / "records" / f"{k}.json")
    third = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    assert third.returncode == 0, third.stderr[-3000:]
    assert "recording the detector again" in third.stderr
    assert json.load(open(out / "records" / f"{det['id']}.json"))["sha256"] == det["sha256"]
