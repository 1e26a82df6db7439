"""``harness tune``: Optuna studies whose trials run as Ray stages (harness/tune/).

A smoke study of tiny ACT runs uninterrupted; the same study is SIGKILLed half-way and rerun, and
ends with the same trials (slot by slot: parameters, states, values, intermediate values) and the
same best value. A toy method whose validation success is a known function of its parameter shows
the median pruner stopping trials (and their training). The search spaces match the tune files,
``options_from`` reaches a trained checkpoint's config, and bad tune files exit 2 with one line.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import yaml
from pydantic.dataclasses import dataclass

from methods.checkpoint import read_header, save_checkpoint
from methods.config import MethodConfig
from methods.runner import Runner
from tests.waits import SUBPROCESS_WAIT_S

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TUNE_FILES = sorted(f for f in os.listdir(os.path.join(ROOT, "sweeps")) if f.startswith("tune_"))
COMPARED = ["slot", "state", "value", "best_step", "intermediate_values", "options"]


def env():
    return dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled", OMP_NUM_THREADS="1")


def tune_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "harness", "tune", *args, "--num-cpus", "2", "--no-progress"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(tune_cmd(*args), cwd=ROOT, env=env(), capture_output=True, text=True, timeout=300)


def trials(run_dir: str) -> pd.DataFrame:
    return pd.read_parquet(os.path.join(run_dir, "trials.parquet"))


def finished_by_slot(run_dir: str) -> pd.DataFrame:
    d = trials(run_dir)
    return d[~d["interrupted"]][COMPARED].sort_values("slot").reset_index(drop=True)


# ------------------------------------------------------------------ the smoke study of tiny ACT
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("tune") / "ref")
    r = run("sweeps/tune_act.yaml", "--profile", "smoke", "--out", out, "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    return {"dir": out, "summary": json.loads(r.stdout)}


@pytest.mark.integration
@pytest.mark.slow
def test_the_smoke_study_writes_its_trials_best_options_and_figures(reference):
    s, out = reference["summary"], reference["dir"]
    assert (s["finished"], s["trials"], s["interrupted"]) == (4, 4, 0)
    d = trials(out)
    assert len(d) == 4 and sorted(d["slot"]) == [0, 1, 2, 3] and set(d["state"]) <= {"complete", "pruned"}
    for _, t in d.iterrows():                   # a value per saved checkpoint (ACT smoke: steps 10 and 20)
        assert set(json.loads(t["intermediate_values"])) <= {"10", "20"}
    best = yaml.safe_load(open(os.path.join(out, "best.yaml")))
    assert best["study"] == "tune_act.smoke" and best["method"] == "act" and best["value"] == s["best_value"]
    assert set(best["options"]) == {"lr", "chunk_size", "kl_weight", "dropout", "temporal_agg"}
    assert best["storage"] == "journal:optuna_journal.log"          # the run folder's, wherever it ran
    for name in ("optimization_history", "param_importances"):
        assert os.path.isfile(os.path.join(out, "figures", f"{name}.png")), s["figures"]
    st = subprocess.run([sys.executable, "-m", "harness", "status", out], cwd=ROOT, env=env(),
                        capture_output=True, text=True, timeout=SUBPROCESS_WAIT_S)
    assert st.returncode == 0 and "4/4 trials finished" in st.stdout, st.stdout + st.stderr[-2000:]
    assert f"best value {s['best_value']:.3f} (slot {s['best_slot']})" in st.stdout
    assert open(os.path.join(out, "storage.txt")).read() == "journal:optuna_journal.log\n"
    written = json.load(open(os.path.join(out, "summary.json")))   # no path of this machine in it
    assert os.path.abspath(out) not in json.dumps(written) and written["best_yaml"] == "best.yaml"
    recs = os.listdir(os.path.join(out, "records"))
    assert sum(r.startswith("demos-") for r in recs) == 1          # one dataset, shared by every trial
    assert not any(r.startswith("test-") for r in recs)             # never the test split
    assert all(json.load(open(os.path.join(out, "records", r)))["split"] == "val"
               for r in recs if r.startswith("eval-"))


def running_in_journal(out: str) -> int:
    """The trials a study's journal holds as running (read from a copy, as `harness status` does)."""
    import shutil
    import tempfile

    import optuna
    from optuna.trial import TrialState

    from harness.tune import JOURNAL, open_storage, repair_journal
    if not os.path.isfile(os.path.join(out, JOURNAL)):
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        copy = os.path.join(tmp, JOURNAL)
        shutil.copyfile(os.path.join(out, JOURNAL), copy)
        repair_journal(copy)
        study = optuna.load_study(study_name="tune_act.smoke", storage=open_storage("journal", copy))
        return sum(t.state == TrialState.RUNNING for t in study.get_trials(deepcopy=False))


@pytest.mark.integration
@pytest.mark.slow
def test_a_killed_study_resumes_to_the_uninterrupted_trials(reference, tmp_path):
    import shutil
    out = str(tmp_path / "run")
    for d in ("datasets", "records"):                  # the reference's demos: a shared stage, found done
        shutil.copytree(os.path.join(reference["dir"], d), os.path.join(out, d),
                        ignore=lambda _, names: [n for n in names if n.startswith(("eval-", "train-"))])
    proc = subprocess.Popen(tune_cmd("sweeps/tune_act.yaml", "--profile", "smoke", "--out", out), cwd=ROOT, env=env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    status = os.path.join(out, "tune_status.json")
    deadline = time.time() + SUBPROCESS_WAIT_S
    seen, frozen_running = None, 0
    while time.time() < deadline and proc.poll() is None:
        try:
            seen = json.load(open(status))
        except (OSError, ValueError):
            seen = None
        if seen and seen["finished"] >= 1 and seen["running"]:
            # half-way: a trial finished, others running. Freeze the driver, then read its journal:
            # the status file can be older than the journal (a loaded machine), so the kill comes
            # only while the journal itself holds a running trial
            proc.send_signal(signal.SIGSTOP)
            frozen_running = running_in_journal(out)
            if frozen_running:
                break
            proc.send_signal(signal.SIGCONT)
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert seen and 1 <= seen["finished"] < 4 and seen["running"] and frozen_running >= 1, (seen, proc.returncode)
    # `harness status` reads the killed study (a copy of its journal) and says how to go on
    st = subprocess.run([sys.executable, "-m", "harness", "status", out, "--json"], cwd=ROOT, env=env(),
                        capture_output=True, text=True, timeout=SUBPROCESS_WAIT_S)
    assert st.returncode == 0, st.stderr[-2000:]
    st = json.loads(st.stdout)
    assert (st["study"], st["state"], st["trials"]) == ("tune_act.smoke", "stopped", 4)
    assert seen["finished"] <= st["finished"] < 4
    r = run("sweeps/tune_act.yaml", "--profile", "smoke", "--out", out, "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["finished"] == 4 and s["complete"] + s["pruned"] == 4
    assert s["interrupted_marked"] == frozen_running, (seen, s)   # the trials the kill left running, marked failed ...
    d = trials(out)
    killed = d[d["interrupted"]]
    assert len(killed) == s["interrupted_marked"] and set(killed["state"]) == {"fail"}
    # ... and their slots run again (an attempt killed right after its ask may have no slot yet)
    assert set(killed["slot"].dropna()) <= set(d[~d["interrupted"]]["slot"])
    got, want = finished_by_slot(out), finished_by_slot(reference["dir"])
    try:
        pd.testing.assert_frame_equal(got, want)
    except AssertionError as e:
        raise AssertionError(f"{e}\nresumed:\n{got.to_string()}\nuninterrupted:\n{want.to_string()}") from None
    assert s["best_value"] == reference["summary"]["best_value"]
    assert s["best_params"] == reference["summary"]["best_params"]


@pytest.mark.integration
@pytest.mark.slow
def test_options_from_reaches_the_trained_config(reference, tmp_path):
    from harness.sweep.plan import build_plan
    from harness.sweep.spec import spec_to_yaml
    from harness.sweep.load import load_spec, validate_doc
    from harness.sweep.stages import run_train
    best_path = str(tmp_path / "best.yaml")
    with open(os.path.join(reference["dir"], "best.yaml")) as f:
        text = f.read()
    open(best_path, "w").write(text)
    tuned = yaml.safe_load(text)["options"]
    p = tmp_path / "s.yaml"
    entry = {"name": "act", "options_from": best_path}
    grid = {"tasks": ["open_drawer"], "demos": [2], "methods": [entry]}
    p.write_text(yaml.safe_dump({"name": "uses_tuned", "grid": grid}))
    spec = load_spec(str(p), "smoke")
    cell = build_plan(spec).runnable[0]
    assert {k: cell.config[k] for k in tuned} == tuned
    assert spec.grid.methods[0].tuned["study"] == "tune_act.smoke"
    os.remove(best_path)                               # the resolved spec keeps what the file gave
    again = build_plan(validate_doc(yaml.safe_load(spec_to_yaml(spec)))).runnable[0]
    assert again.config == cell.config
    ds = os.path.join(reference["dir"], "datasets")
    data = [os.path.join(dp, f) for dp, _, fs in os.walk(ds) for f in fs if f.endswith(".h5")]
    got = run_train(cell.method, cell.profile, cell.config, data, str(tmp_path / "ck"), "policy")
    header = read_header(got["checkpoints"][-1]["path"])
    assert {k: header["config"][k] for k in tuned} == tuned


def test_a_bad_options_from_exits_2_naming_the_entry(tmp_path, capsys):
    from harness.cli import main
    best = tmp_path / "best.yaml"
    best.write_text(yaml.safe_dump({"study": "tune_act.cpu", "method": "act", "options": {"lr": 1e-4}}))
    for entry, message in (({"name": "act", "options_from": str(tmp_path / "none.yaml")},
                            "grid.methods[0].options_from: no such file"),
                           ({"name": "diffusion_policy", "options_from": str(best)},
                            "grid.methods[0].options_from: " + repr(str(best)) + " holds options tuned for 'act'")):
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump({"name": "s", "grid": {"tasks": ["open_drawer"], "methods": [entry]}}))
        assert main(["sweep", str(p), "--dry-run"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and "\n" not in err, err


# ------------------------------------------------------------------ pruning, on a toy method
@dataclass
class ToyTuneConfig(MethodConfig):
    quality: float = 0.5          # the validation success of the last checkpoint
    steps: int = 3                # checkpoints at steps 1..steps
    step_s: float = 0.0           # seconds of "training" before each checkpoint after the first
    episodes: int = 4             # the validation episodes the curve is made for


def toy_curve(quality: float, step: int, steps: int = 3, episodes: int = 4) -> float:
    """The toy's validation success at a checkpoint: episode i succeeds when (i + 1/2) / episodes is
    below quality x (1/2 + step / (2 steps)), which rises to quality at the last step."""
    return sum((i + 0.5) / episodes < quality * (steps + step) / (2 * steps) for i in range(episodes)) / episodes


class ToyTuneRunner(Runner):
    """Trains nothing: a checkpoint per step; its validation success is :func:`toy_curve`."""
    name = "toy_tune"
    config_cls = ToyTuneConfig
    policies = ("policy",)

    @staticmethod
    def search_space(trial):
        return {"quality": trial.suggest_float("quality", 0.0, 1.0)}

    def train(self, datasets, out_dir, policy=None, progress=True):
        ck = []
        for s in range(1, self.config.steps + 1):
            time.sleep(self.config.step_s if s > 1 else 0.0)
            ck.append(save_checkpoint(os.path.join(out_dir, f"policy_{s}.safetensors"),
                                      {"w": __import__("torch").zeros(1)}, method=self.name, policy="policy", step=s,
                                      config=self.config.to_dict()))
        return {"policy": ck}

    def load(self, checkpoints):
        self.step = read_header(checkpoints["policy"])["step"]

    def run_episode(self, env, seed, acting_arm=None, max_steps=None):
        c = self.config
        i = seed % 100_000                             # the episode's index in its split
        ok = (i + 0.5) / c.episodes < c.quality * (c.steps + self.step) / (2 * c.steps)
        out = dict(seed=seed, acting_arm=acting_arm or "right", success=bool(ok),
                   failure="success" if ok else "toy", steps=0)
        try:
            from methods.runner import EpisodeResult
        except ImportError:
            return out
        return EpisodeResult(**out)


def toy_tune(out: str, **over) -> dict:
    return {"name": "toy_tune", "method": "tests.test_tune:ToyTuneRunner", "tasks": ["open_drawer"], "demos": 1,
            "trials": 5, "parallel": 2, "sampler": {"name": "random", "seed": 0},
            "pruner": {"name": "median", "n_startup_trials": 1},
            "budget": {"options": {"step_s": 1.5}}, "variation": {"cameras": ["front"]},
            "evaluation": {"val_episodes": 4, "image_size": 16, "shard_episodes": 0},
            "resources": {"train": {"cpus": 0.5}, "eval": {"cpus": 0.5}}, "output": out, **over}


@pytest.mark.integration
@pytest.mark.slow
def test_the_median_pruner_stops_trials_below_the_median(tmp_path):
    out = str(tmp_path / "toy")
    p = tmp_path / "toy.yaml"
    p.write_text(yaml.safe_dump(toy_tune(out)))
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    d = trials(out).sort_values("slot")
    assert s["finished"] == 5 and s["pruned"] >= 1, d
    for _, t in d.iterrows():
        iv = {int(k): v for k, v in json.loads(t["intermediate_values"]).items()}
        q = t["params_quality"]
        assert iv == {k: toy_curve(q, k) for k in iv}                  # the known curve, checkpoint by checkpoint
        if t["state"] == "complete":
            assert sorted(iv) == [1, 2, 3] and t["value"] == max(iv.values())
        else:                                          # pruned: no checkpoint evaluated after the pruning
            assert t["state"] == "pruned" and max(iv) < 3
    pruned = d[d["state"] == "pruned"]
    recs = set(os.listdir(os.path.join(out, "records")))
    trained = {json.load(open(os.path.join(out, "records", f)))["config"]["quality"] for f in recs
               if f.startswith("train-")}
    assert any(q not in trained for q in pruned["params_quality"])   # a pruned trial's training was cancelled


@pytest.mark.integration
@pytest.mark.slow
def test_ctrl_c_stops_a_study_and_the_same_command_ends_it_as_an_uninterrupted_one(tmp_path):
    """SIGINT half-way through a study (the stop ``harness sweep`` has, ``Sweep.stoppable``): exit
    130 saying how to go on, the trials in flight told failed by the stopping driver itself (the
    rerun finds none left running), and the same command ends with the uninterrupted study's trials."""
    ref, out = str(tmp_path / "ref"), str(tmp_path / "run")
    for d in (ref, out):             # 3 s a checkpoint: a trial is in flight when the signal comes
        doc = toy_tune(d, budget={"options": {"step_s": 3.0}})
        (tmp_path / f"{os.path.basename(d)}.yaml").write_text(yaml.safe_dump(doc))
    r = run(str(tmp_path / "ref.yaml"), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    proc = subprocess.Popen(tune_cmd(str(tmp_path / "run.yaml")), cwd=ROOT, env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline, seen = time.time() + SUBPROCESS_WAIT_S, None
    while time.time() < deadline and proc.poll() is None:
        try:
            seen = json.load(open(os.path.join(out, "tune_status.json")))
        except (OSError, ValueError):
            seen = None
        if seen and seen["finished"] >= 1 and seen["running"]:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    so, se = proc.communicate(timeout=SUBPROCESS_WAIT_S)
    assert proc.returncode == 130, (seen, se[-3000:])
    assert "stopped: rerun the same command to resume" in so
    stopped = trials(out)
    assert stopped["interrupted"].any() and (~stopped["interrupted"]).sum() < 5, stopped
    r = run(str(tmp_path / "run.yaml"), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["finished"] == 5 and s["interrupted_marked"] == 0, s
    pd.testing.assert_frame_equal(finished_by_slot(out), finished_by_slot(ref))


# ------------------------------------------------------------------ the search spaces and bad input
@pytest.mark.parametrize("name", TUNE_FILES)
def test_the_search_spaces_ranges_match_the_tune_file(name):
    import optuna

    from harness.tune import NarrowedTrial, load_tune, runner_space, space_of
    from methods.runner import get_runner
    path = os.path.join(ROOT, "sweeps", name)
    for profile in ("smoke", "cpu", "paper"):
        tune = load_tune(path, profile)
        cls = get_runner(tune.method)
        base, space = runner_space(cls), space_of(tune)
        assert list(space) == list(base)
        for k, d in space.items():
            given = tune.search_space.get(k)
            if given is None:
                assert d == base[k]
            elif isinstance(given, dict):
                assert (d.low, d.high) == (float(given["low"]), float(given["high"]))
            else:
                assert list(d.choices) == (given if isinstance(given, list) else [given])
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
        for _ in range(20):
            trial = study.ask()
            opts = cls.search_space(NarrowedTrial(trial, space))
            for k, d in space.items():
                assert d._contains(d.to_internal_repr(opts[k])), (name, profile, k, opts[k])
            study.tell(trial, 0.0)


def test_a_narrowed_space_is_what_trials_draw(tmp_path):
    import optuna

    from harness.tune import NarrowedTrial, load_tune, space_of
    from methods.act.runner import ACTRunner
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump({"name": "n", "method": "act", "tasks": ["open_drawer"], "demos": 2, "trials": 3,
                                 "search_space": {"lr": {"low": "2e-5", "high": 5e-5}, "chunk_size": [50],
                                                  "temporal_agg": False}}))
    space = space_of(load_tune(str(p)))
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(10):
        o = ACTRunner.search_space(NarrowedTrial(study.ask(), space))
        assert 2e-5 <= o["lr"] <= 5e-5 and o["chunk_size"] == 50 and o["temporal_agg"] is False
        assert o["kl_weight"] in (1.0, 10.0, 100.0)    # not narrowed: the runner's


BAD = [
    ({"search_space": {"foo": [1]}}, "search_space.foo: unknown parameter 'foo'"),
    ({"search_space": {"lr": {"low": 1e-6, "high": 1e-4}}}, "search_space.lr.low: 1e-06 is outside act's range"),
    ({"search_space": {"chunk_size": [20, 30]}}, "search_space.chunk_size[1]: 30 is not one of act's choices"),
    ({"search_space": {"chunk_size": {"low": 20, "high": 50}}}, "search_space.chunk_size: chunk_size is a choice"),
    ({"pruner": {"name": "median", "patience": 3}}, "pruner.patience: unknown key 'patience'"),
    ({"evaluation": {"test_episodes": 5}}, "evaluation.test_episodes: unknown key"),
    ({"objective": {"metric": "test_success"}}, "objective.metric:"),
    ({"method": "voxposer"}, "method: voxposer trains nothing"),
    ({"budget": {"options": {"chunk_size": 20}}}, "budget.options.chunk_size: chunk_size is a search-space parameter"),
    ({"budget": {"options": {"stepz": 20}}}, "budget.options.stepz: unknown option"),
    ({"tasks": ["open_door"]}, "tasks[0]: unknown task 'open_door'"),
    ({"profiles": {"smoke": {"sampler": {"seed": -1}}}}, "profiles.smoke.sampler.seed:"),
]


@pytest.mark.parametrize("over,message", BAD, ids=[m.split(":")[0] for _, m in BAD])
def test_a_bad_tune_file_exits_2_with_one_line(tmp_path, capsys, over, message):
    from harness.cli import main
    doc = {"name": "bad", "method": "act", "tasks": ["open_drawer"], "demos": 2, "trials": 2,
           "output": str(tmp_path / "run"), **over}
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump(doc))
    assert main(["tune", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and message in err, err
    assert not os.path.exists(tmp_path / "run")


def test_a_storage_holding_another_tune_files_study_is_refused(tmp_path, capsys):
    import optuna

    from harness.cli import main
    url = f"sqlite:///{tmp_path / 'studies.db'}"
    optuna.create_study(study_name="same.smoke", storage=url).set_user_attr("tune_definition", {"method": "other"})
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump({"name": "same", "method": "act", "tasks": ["open_drawer"], "demos": 2, "trials": 2,
                                 "output": str(tmp_path / "run")}))
    assert main(["tune", str(p), "--storage", url]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds a study 'same.smoke' of another tune file" in err and "\n" not in err, err
    assert not os.path.exists(tmp_path / "run")
    assert main(["tune", str(p), "--dry-run", "--storage", url]) == 2


@pytest.mark.integration
def test_dry_run_prints_the_study_without_writing(tmp_path, capsys):
    from harness.cli import main
    assert main(["tune", "sweeps/tune_act.yaml", "--profile", "cpu", "--dry-run", "--json",
                 "--out", str(tmp_path / "run")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["study"], d["trials"], d["demos"], d["tasks"]) == ("tune_act.cpu", 16, 10, ["open_drawer"])
    # the cpu profile's trials train 2000 steps with a checkpoint every 500
    assert d["budget"]["steps"] == 2000 and d["per_trial"]["checkpoints_per_train"] == 4 and d["val_episodes"] == 10
    # costed from the committed records' measured rates (results/*/records hold cpu ACT stages)
    c = d["cost"]
    assert c["unmeasured"] == [] and c["per_trial_cpu_hours"] > 0
    assert c["study_cpu_hours_at_most"] == pytest.approx(16 * c["per_trial_cpu_hours"])
    assert c["study_wall_hours_at_most"] == pytest.approx(8 * c["per_trial_cpu_hours"])
    assert c["shared_stages"] == 0 and c["shared_cpu_hours"] == 0
    assert not os.path.exists(tmp_path / "run")


def test_dry_run_prices_a_learned_detector_once_for_the_study(tmp_path, capsys):
    """A study whose options name a learned detector: its stage costs once, beside the trials, at
    the rates of the detector trainings committed under results/ (results/detection-cpu)."""
    from harness.cli import main
    from harness.sweep import cost
    from harness.sweep.load import load_spec
    from harness.sweep.plan import build_plan
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump({"name": "det", "method": "voxact_b", "tasks": ["open_drawer"], "demos": 10,
                                 "profile": "cpu", "trials": 4, "parallel": 2,
                                 "budget": {"options": {"test_detector": "learned"}}}))
    assert main(["tune", str(p), "--dry-run", "--json", "--out", str(tmp_path / "run")]) == 0
    c = json.loads(capsys.readouterr().out)["cost"]
    assert c["unmeasured"] == [] and c["shared_stages"] == 1
    # the same stage's price in a sweep that names the same detector
    s = tmp_path / "s.yaml"
    s.write_text(yaml.safe_dump({"name": "s", "profile": "cpu", "grid": {
        "tasks": ["open_drawer"], "demos": [10], "methods": [{"name": "voxact_b", "options": {"test_detector": "learned"}}]}}))
    plan = build_plan(load_spec(str(s)))
    (det,) = [st for st in cost.stage_seconds(plan, set(), cost.measured_rates(cost.record_dirs(None))).values()
              if st.kind == "detector"]
    assert c["shared_cpu_hours"] == pytest.approx(det.seconds / 3600) and c["shared_cpu_hours"] > 0
    assert c["study_cpu_hours_at_most"] == pytest.approx(4 * c["per_trial_cpu_hours"] + c["shared_cpu_hours"])


def test_a_tune_file_s_variation_picks_the_simulator_of_every_trial():
    """``variation: {sim: sapien}`` in a tune file: the trials' demos, training and validation run
    on SAPIEN (the demo stages are SAPIEN's), as a sweep's variation would have them."""
    from harness.sweep.plan import build_plan
    from harness.tune import checked_trial_spec, first_value, load_tune, space_of
    tune = load_tune(os.path.join(ROOT, "sweeps", "tune_act.yaml"), "smoke", ["variation={sim: sapien}"])
    space = space_of(tune)
    spec = checked_trial_spec(tune, {k: first_value(d) for k, d in space.items()}, "search_space")
    cell = build_plan(spec).runnable[0]
    assert cell.variation["sim"] == cell.variation["test_sim"] == "sapien"
    assert {d.spec["sim"] for d in cell.demo_stages} == {"sapien"}
    assert tune.definition()["variation"]["sim"] == "sapien"     # another study than PyBullet's
    assert load_tune(os.path.join(ROOT, "sweeps", "tune_act.yaml"), "smoke").definition() != tune.definition()


@pytest.mark.integration
def test_a_trial_stage_no_node_can_run_is_refused_before_the_study_is_touched(tmp_path):
    """resources.train.gpus=1 on this GPU-less machine's local Ray: one line naming the stage kind,
    what it asks and what the nodes have, exit 2, and no study, tune file copy or record written."""
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump({"name": "gpu", "method": "act", "tasks": ["open_drawer"], "demos": 1, "trials": 2,
                                 "output": str(tmp_path / "run"), "resources": {"train": {"cpus": 1, "gpus": 1}}}))
    r = subprocess.run(tune_cmd(str(p)), cwd=ROOT, env=env(), capture_output=True, text=True,
                       timeout=SUBPROCESS_WAIT_S)
    assert r.returncode == 2, r.stderr[-3000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: resources.train: the train stages ask 1 CPUs, 1 GPUs; no node of the cluster "
                           "has that (1 node: 2 CPUs, 0 GPUs"), last
    left = set(os.listdir(tmp_path / "run")) if os.path.isdir(tmp_path / "run") else set()
    assert not left & {"tune.yaml", "optuna_journal.log", "records", "trials.parquet"}, left


@pytest.mark.integration
@pytest.mark.slow
def test_a_study_whose_options_name_a_learned_detector_trains_it_once_and_evaluates_with_it(tmp_path):
    """A trial's options that name ``test_detector: learned`` without a file get the sweep's
    detector stage (trained once, shared by the trials), and every validation evaluation loads
    its file: the evaluation records' tags say so."""
    p = tmp_path / "t.yaml"
    train = {"episodes": 1, "every": 1000, "steps": 20, "width": 8, "batch_size": 4}
    p.write_text(yaml.safe_dump({
        "name": "det", "method": "voxact_b", "tasks": ["open_drawer"], "demos": 1, "trials": 2, "parallel": 2,
        "sampler": {"name": "random", "seed": 0}, "pruner": {"name": "none"},
        "budget": {"options": {"test_detector": "learned", "test_detector_config": {"train": train}}},
        "evaluation": {"val_episodes": 1, "image_size": 96, "max_steps": 40}}))
    out = str(tmp_path / "run")
    r = run(str(p), "--out", out, "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    recs = [json.load(open(os.path.join(out, "records", f))) for f in sorted(os.listdir(os.path.join(out, "records")))]
    detectors = [x for x in recs if x["stage"] == "detector"]
    assert len(detectors) == 1 and os.path.isfile(os.path.join(out, detectors[0]["path"]))
    evals = [x for x in recs if x["stage"] in ("eval", "shard")]
    assert evals and all(x["tags"]["detector"] == "learned" for x in evals)
    assert len(trials(out)) == 2 and (trials(out)["state"] == "complete").all()
