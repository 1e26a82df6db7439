"""A training killed mid-way goes on from its resume file to the same weights as one that never
stopped: VoxAct-B (LAMB, its batch generator), ACT (Adam) and Diffusion Policy (scheduler and
EMA), each killed with SIGKILL in a child process after its first checkpoint (or, with resume files
every step, before it), then resumed here.
Two demos of open_drawer, recorded once; one torch thread (shared CPUs)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from safetensors.torch import load_file

from methods import resume as resuming
from methods.checkpoint import CheckpointError, read_header
from methods.runner import get_runner
from tasks.demos import DemoSpec, record_demos
from tests.waits import SUBPROCESS_WAIT_S

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS, EVERY = 40, 5
CONFIGS = {
    "voxact_b": ({"steps": STEPS, "checkpoint_every": EVERY, "num_threads": 1}, "acting"),
    "act": ({"steps": STEPS, "checkpoint_every": EVERY, "num_threads": 1, "image_size": 32, "batch_size": 4,
             "chunk_size": 10, "cameras": ["front"]}, "policy"),
    "diffusion_policy": ({"steps": STEPS, "checkpoint_every": EVERY, "num_threads": 1, "image_size": 32,
                          "batch_size": 4, "cameras": ["front"]}, "policy"),
}
CHILD = """
import json, sys, torch
torch.set_num_threads(1)
from methods.runner import get_runner
method, config, data, out, policy = json.loads(sys.argv[1])
get_runner(method)(config, profile="smoke").train([data], out, policy=policy, progress=False, resume=True)
"""


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    return record_demos(DemoSpec(task="open_drawer", num=2, image_size=64), str(tmp_path_factory.mktemp("resume_demos")),
                        progress=False)


def _log_rows(out: str, policy: str) -> list[list[str]]:
    name = f"{policy}_train_log.csv" if os.path.isfile(os.path.join(out, f"{policy}_train_log.csv")) else "train_log.csv"
    with open(os.path.join(out, name)) as f:
        rows = [line.rstrip("\n").split(",") for line in f]
    wall = rows[0].index("wall_s") if "wall_s" in rows[0] else None        # VoxAct-B's clock column
    return [[v for i, v in enumerate(r) if i != wall] for r in rows]


def _kill_after_first_checkpoint(method: str, config: dict, data: str, out: str, policy: str,
                                 resume_every_s: float | None = None) -> int:
    """Starts the training in a child process and SIGKILLs it as soon as its resume file appears;
    returns the step the file holds. ``resume_every_s``: the child's VOXACTB_RESUME_EVERY_S."""
    env = {**os.environ, "PYTHONPATH": ROOT, "OMP_NUM_THREADS": "1"}
    if resume_every_s is not None:
        env["VOXACTB_RESUME_EVERY_S"] = str(resume_every_s)
    child = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps([method, config, data, out, policy])],
                             cwd=ROOT, env=env, stderr=subprocess.PIPE)
    path = resuming.resume_path(out, policy)
    deadline = time.time() + SUBPROCESS_WAIT_S
    while not os.path.isfile(path) and child.poll() is None and time.time() < deadline:
        time.sleep(0.002)
    child.send_signal(signal.SIGKILL)
    _, err = child.communicate()
    assert os.path.isfile(path), f"no resume file before the child ended: {err.decode()[-2000:]}"
    return int(torch.load(path, weights_only=True)["step"])


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(CONFIGS))
def test_a_killed_training_resumes_to_the_weights_of_one_that_never_stopped(method, demo_file, tmp_path):
    config, policy = CONFIGS[method]
    cls = get_runner(method)
    assert cls.resumable_training
    whole = cls(config, profile="smoke").train([demo_file], str(tmp_path / "whole"), policy=policy, progress=False,
                                               resume=True)[policy]
    assert not os.path.exists(resuming.resume_path(str(tmp_path / "whole"), policy))   # finished: removed

    out = str(tmp_path / "killed")
    step = _kill_after_first_checkpoint(method, config, demo_file, out, policy)
    assert EVERY <= step < STEPS and step % EVERY == 0
    resumed = cls(config, profile="smoke").train([demo_file], out, policy=policy, progress=False, resume=True)[policy]

    assert [c.step for c in resumed] == [c.step for c in whole] == list(range(EVERY, STEPS + 1, EVERY))
    a, b = load_file(whole[-1].path), load_file(resumed[-1].path)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), "resumed weights differ"
    assert _log_rows(str(tmp_path / "whole"), policy) == _log_rows(out, policy)    # each step logged once
    assert read_header(resumed[-1].path)["training"].get("resumed_at") == [step]
    assert "resumed_at" not in read_header(whole[-1].path)["training"]
    assert not os.path.exists(resuming.resume_path(out, policy))


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("method", ["voxact_b", "diffusion_policy"])
def test_a_training_killed_between_checkpoints_resumes_from_its_timed_resume_file(method, demo_file, tmp_path):
    """Between checkpoints a resume file is written once RESUME_EVERY_S has passed (0 here: after
    every step), so the child killed at step 1, before any checkpoint, goes on from step 1."""
    config, policy = CONFIGS[method]
    cls = get_runner(method)
    whole = cls(config, profile="smoke").train([demo_file], str(tmp_path / "whole"), policy=policy, progress=False)[policy]
    out = str(tmp_path / "killed")
    step = _kill_after_first_checkpoint(method, config, demo_file, out, policy, resume_every_s=0)
    assert 0 < step < EVERY, step
    resumed = cls(config, profile="smoke").train([demo_file], out, policy=policy, progress=False, resume=True)[policy]
    assert [c.step for c in resumed] == [c.step for c in whole]
    a, b = load_file(whole[-1].path), load_file(resumed[-1].path)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), "resumed weights differ"
    assert _log_rows(str(tmp_path / "whole"), policy) == _log_rows(out, policy)
    assert read_header(resumed[-1].path)["training"].get("resumed_at") == [step]


def test_the_resume_schedule_writes_at_checkpoints_and_after_every_s_between_them():
    s = resuming.Schedule(steps=10, every_s=3600)
    assert [s.due(k, checkpointed=k % 5 == 0) for k in range(1, 11)] == [False] * 4 + [True] + [False] * 5
    assert all(resuming.Schedule(steps=10, every_s=0).due(k, False) for k in range(1, 10))
    assert not resuming.Schedule(steps=10, every_s=0).due(10, True)     # a finished training keeps none


@pytest.mark.integration
@pytest.mark.slow
def test_a_resume_file_of_another_configuration_is_refused(demo_file, tmp_path):
    config, policy = CONFIGS["act"]
    out = str(tmp_path / "run")
    _kill_after_first_checkpoint("act", config, demo_file, out, policy)
    other = {**config, "lr": 0.5}
    with pytest.raises(CheckpointError, match="another configuration"):
        get_runner("act")(other, profile="smoke").train([demo_file], out, progress=False, resume=True)
    # without resume, a training starts over and leaves no resume file behind
    got = get_runner("act")(other, profile="smoke").train([demo_file], out, progress=False)["policy"]
    assert got[-1].step == STEPS


def test_a_field_added_since_the_file_was_written_is_the_same_configuration():
    """A resume file written before a config field existed resumes under the code that has it,
    while the field holds the value that reproduces the earlier code; any other change refuses."""
    from methods.resume import same_config
    before = {"lr": 0.001, "steps": 10, "cameras": ["front"]}
    added = {"test_detector": None, "test_detector_config": {}}
    assert same_config(before, {**before, "cameras": ("front",), **added}, added)
    assert not same_config(before, {**before, **added, "test_detector": "learned"}, added)
    assert not same_config(before, {**before, **added, "lr": 0.01}, added)
    assert not same_config(before, {**before, "new_field": 1}, added)           # not an added field
    assert not same_config({**before, "gone": 1}, before, added)                 # a field the code lost
    assert not same_config(None, before, added)


def test_a_resume_file_counts_the_seconds_of_every_segment(tmp_path):
    """``elapsed_s``: each segment from its ``load`` to its last ``save``, summed over the segments,
    so a resumed training's record can say what all of it cost (``resumed_wall_s``)."""
    out, kw = str(tmp_path), dict(config={}, states={}, generators={}, checkpoints=[])
    assert resuming.elapsed(out, "acting") == 0.0                 # no file: nothing ran before
    assert resuming.load(out, "acting", {}) is None               # a training from its first step
    time.sleep(0.2)
    resuming.save(out, "acting", 5, resumed_at=[], **kw)
    first = resuming.elapsed(out, "acting")
    assert 0.2 <= first < 5.0
    assert resuming.load(out, "acting", {}) is not None           # the next segment, after a stop
    time.sleep(0.2)
    resuming.save(out, "acting", 9, resumed_at=[5], **kw)
    assert resuming.elapsed(out, "acting") >= first + 0.2
    assert resuming.elapsed(out, "stabilizing") == 0.0            # another policy's file: none
