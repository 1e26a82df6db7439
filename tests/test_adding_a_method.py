"""docs/adding-a-method.md's examples, run end to end: train on 2 demos, save, load,
evaluate 2 episodes; and named the way a sweep names an external method."""
from __future__ import annotations

import importlib
import json
import os
import re
import sys

import pytest

from harness.evaluation.evaluate import evaluate
from methods.runner import get_runner
from tasks.demos import DemoSpec, record_demos

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _example_source() -> str:
    """docs/adding-a-method.md's first example (the README links it)."""
    return _docs_example(1)


@pytest.mark.integration
@pytest.mark.slow
def test_docs_first_example_trains_saves_loads_and_evaluates(tmp_path, monkeypatch):
    pkg = tmp_path / "my_methods"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "mean_keyframe.py").write_text(_example_source())
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("my_methods", None)
    importlib.invalidate_caches()

    cls = get_runner("my_methods.mean_keyframe:MeanKeyframeRunner")   # the sweep's external form
    assert cls.name == "mean_keyframe" and get_runner("mean_keyframe") is cls
    demos = record_demos(DemoSpec(task="hand_over_item", num=2, image_size=96), str(tmp_path / "d"), progress=False)
    ck = cls().train([demos], str(tmp_path / "ck"))
    assert os.path.isfile(ck["policy"][0].path)
    runner = cls()
    assert runner.tags() == {"detector": "sim_mask"}     # results name the stand-in it reads
    runner.load({"policy": ck["policy"][0].path})
    res = evaluate(runner, "hand_over_item", 2, image_size=96, progress=False)
    assert res["episodes"] == 2 and len(res["per_episode"]) == 2
    # the toy policy's mean poses need not be reachable: every episode ends with a recorded outcome
    from harness.sweep.schema import FAILURE_CAUSES
    assert all(p["failure"] in FAILURE_CAUSES for p in res["per_episode"]), res["per_episode"]


def test_a_runner_that_cannot_act_fails_where_it_is_defined():
    import pytest

    from methods.runner import Runner
    with pytest.raises(TypeError, match="must implement act"):
        class Silent(Runner):       # noqa: F841 - defining it is the test
            name = "silent"


def test_a_method_package_is_found_without_a_central_list(tmp_path, monkeypatch):
    """A new package beside methods/act, methods/voxact_b, ... registers itself: the registry
    imports every package under methods/ (here a folder added to the package's path)."""
    import methods
    from methods.runner import REGISTRY, known_methods
    pkg = tmp_path / "tiny_method"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from methods.runner import Runner, register\n\n\n"
        "@register\nclass TinyRunner(Runner):\n    name = 'tiny_method'\n\n"
        "    def act(self, obs):\n        return None\n")
    monkeypatch.setattr(methods, "__path__", [*methods.__path__, str(tmp_path)])
    monkeypatch.delitem(REGISTRY, "tiny_method", raising=False)
    sys.modules.pop("methods.tiny_method", None)
    try:
        assert "tiny_method" in known_methods()
    finally:
        REGISTRY.pop("tiny_method", None)
        sys.modules.pop("methods.tiny_method", None)


@pytest.mark.integration
@pytest.mark.slow
def test_docs_first_example_through_a_smoke_sweep_and_a_report(tmp_path):
    """The example as a user adds it: one new package, one YAML line in a sweep; its results row
    carries the runner's label and tags, and the report has a row for it under that label."""
    import subprocess

    import pandas as pd
    import yaml
    pkg = tmp_path / "my_methods"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "mean_keyframe.py").write_text(_example_source())
    out = str(tmp_path / "run")
    spec = {"name": "example", "output": out,
            "grid": {"tasks": ["hand_over_item"], "demos": [10], "seeds": [0],
                     "methods": [{"name": "my_methods.mean_keyframe:MeanKeyframeRunner"}],
                     "variations": [{"cameras": ["front"]}]},
            "evaluation": {"val_episodes": 1, "test_episodes": 2, "image_size": 32}}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(spec))
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{tmp_path}", RAY_AUTH_MODE="disabled")
    r = subprocess.run([sys.executable, "-m", "harness", "sweep", str(path), "--num-cpus", "2", "--no-progress"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = pd.read_parquet(os.path.join(out, "results", "results.parquet"))
    assert len(rows) == 1, rows
    row = rows.iloc[0]
    assert row["method_label"] == "Mean keyframe" and row["runner"] == "my_methods.mean_keyframe:MeanKeyframeRunner"
    assert json.loads(row["tags"]) == {"detector": "sim_mask"} and row["sim"] == "pybullet"
    rep = subprocess.run([sys.executable, "-m", "harness", "report", out, "--no-pdf"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert rep.returncode == 0, rep.stderr[-3000:]
    tex = "".join(open(os.path.join(dp, f)).read() for dp, _, fs in os.walk(os.path.join(out, "report"))
                  for f in fs if f.endswith(".tex"))
    assert r"\textit{Mean keyframe (not in the paper)}" in tex, "the new method's row is missing from the report"


def test_run_episode_must_return_an_episode_result():
    """A runner whose run_episode returns a plain dict is refused by the evaluation, naming the type."""
    import pytest

    from methods.runner import Runner

    class Loose(Runner):
        name = "loose"

        def run_episode(self, env, seed, acting_arm=None, max_steps=None):
            env.reset(seed=seed)
            return {"seed": seed, "success": False}

    with pytest.raises(TypeError, match="Loose.run_episode returned dict, not methods.runner.EpisodeResult"):
        evaluate(Loose(), "open_drawer", 1, cameras=("front",), image_size=16, progress=False)


# ---------------------------------------------------------------- the contract in code
def _docs_example(n: int) -> str:
    """The n-th python block of docs/adding-a-method.md (1-based)."""
    text = open(os.path.join(ROOT, "docs", "adding-a-method.md")).read()
    return re.findall(r"```python\n(.*?)```", text, re.S)[n - 1]


def test_register_refuses_a_name_another_class_holds():
    from methods.runner import REGISTRY, Runner, register

    class First(Runner):
        name = "contract_probe"

        def act(self, obs):
            return None

    class Second(Runner):
        name = "contract_probe"

        def act(self, obs):
            return None

    try:
        register(First)
        assert register(First) is First                      # the same class again: a no-op
        with pytest.raises(ValueError, match="'contract_probe' is taken by .*First; give .*Second a name of its own"):
            register(Second)
        assert REGISTRY["contract_probe"] is First
    finally:
        REGISTRY.pop("contract_probe", None)


def test_the_optional_hooks_are_declared_on_runner_and_detected():
    """Every hook a command calls is declared on Runner (a method without it is refused in one
    line by the command, not an AttributeError); ``implements`` tells the ones a method defines."""
    from methods.runner import BenchRow, Runner, get_runner
    for hook in ("search_space", "load_policy", "keyframe_errors", "keyframe_ceiling", "bench_rows", "bench_train",
                 "voxel_bounds", "voxel_grid", "checkpoint_path", "train_log_path"):
        assert hasattr(Runner, hook), hook
    vox, act, noop = get_runner("voxact_b"), get_runner("act"), get_runner("noop")
    assert vox.implements("keyframe_errors") and vox.implements("keyframe_ceiling") and vox.implements("voxel_grid")
    assert act.implements("search_space") and not act.implements("keyframe_errors")
    assert not noop.implements("search_space") and noop.bench_rows() == []
    with pytest.raises(NotImplementedError):
        noop.search_space(None)
    rows = [r for name in ("voxact_b", "bimanual_peracts", "act", "diffusion_policy", "diffusion_policy_transformer",
                           "voxact_b_wo_vlm") for r in get_runner(name).bench_rows()]
    assert all(isinstance(r, BenchRow) for r in rows)
    train = [r.label for r in rows if r.kind == "train"]
    assert len(train) == len(set(train)) == 7            # the ablation presets add none: VoxAct-B's network
    assert all(r.reference in train for r in rows if r.reference)


def test_the_harness_names_no_method():
    """No string in harness/ is a registered method's name (the reference runners ``expert`` and
    ``noop`` of methods/scripted.py aside): what the harness needs of a method, it asks the runner."""
    import ast
    import glob

    from methods.runner import Runner, known_methods
    names = set(known_methods()) - {"expert", "noop"}
    found = []
    for path in sorted(glob.glob(os.path.join(ROOT, "harness", "**", "*.py"), recursive=True)):
        for node in ast.walk(ast.parse(open(path).read())):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names
                    and not hasattr(Runner, node.value)):      # "act": the hook, not the method
                found.append(f"{os.path.relpath(path, ROOT)}:{node.lineno} {node.value!r}")
    assert not found, found


def _write_package(tmp_path, source: str, module: str) -> None:
    pkg = tmp_path / "my_methods"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / f"{module}.py").write_text(source)


@pytest.mark.integration
@pytest.mark.slow
def test_docs_second_example_trains_logs_saves_loads_and_evaluates(tmp_path, monkeypatch):
    """docs/adding-a-method.md's joint-space example, from a package outside the repository: its
    log is where the progress line reads the step, its checkpoint where the harness lists it."""
    from methods.checkpoint import saved_checkpoints
    from methods.runner import logged_step
    _write_package(tmp_path, _docs_example(2), "linear_bc")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("my_methods", None)
    sys.modules.pop("my_methods.linear_bc", None)
    importlib.invalidate_caches()
    cls = get_runner("my_methods.linear_bc:LinearBCRunner")
    assert cls.name == "linear_bc" and get_runner("linear_bc") is cls
    demos = record_demos(DemoSpec(task="open_drawer", num=1, image_size=32), str(tmp_path / "d"), progress=False)
    out = str(tmp_path / "ck")
    os.makedirs(out)
    ck = cls().train([demos], out)
    assert logged_step(out, "policy") == 20
    assert saved_checkpoints(out, "policy") == {20: ck["policy"][0].path}
    runner = cls()
    runner.load({"policy": ck["policy"][0].path})
    res = evaluate(runner, "open_drawer", 1, image_size=32, max_steps=20, progress=False)
    from harness.sweep.schema import FAILURE_CAUSES
    assert res["episodes"] == 1 and res["per_episode"][0]["failure"] in FAILURE_CAUSES
