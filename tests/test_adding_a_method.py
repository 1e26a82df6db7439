"""The README's "Adding a method" example, run end to end: train on 2 demos, save, load,
evaluate 2 episodes; and named the way a sweep names an external method."""
from __future__ import annotations

import importlib
import os
import re
import sys

from harness.evaluate import evaluate
from methods.runner import get_runner
from tasks.demos import DemoSpec, record_demos

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _example_source() -> str:
    text = open(os.path.join(ROOT, "README.md")).read()
    section = text.split("## Adding a method", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_trains_saves_loads_and_evaluates(tmp_path, monkeypatch):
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
    from harness.schema import FAILURE_CAUSES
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
