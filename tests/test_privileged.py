"""No ground truth reaches a learned policy (issue 14): every learned runner, trained for a few
steps on two real front-camera open_drawer demos, runs one real evaluation episode through
``Runner.run_episode`` with its ``reset`` and ``act`` wrapped, and

- ``reset`` gets a ``tasks.env.PolicyView`` (no task, scene, executor or privileged accessor is
  reachable through its public attributes) and an empty ``info``;
- every observation it gets is an ``Observation`` of cameras, arms and the timestep only;
- ``env.privileged()`` is not called during the runner's calls, except through the stand-in
  channel ``env.stand_in`` (the simulator stand-ins for the VLMs);
- the stand-in channel is read only by runners whose ``tags()["detector"]`` names a stand-in
  (``sim_mask`` / ``sim_box`` / ``ground_truth``), only the fields that stand-in reads, and such a
  runner does read it (its tag is honest).

VoxPoser (no training) runs under the same checks. A coverage check fails when a trainable
runner is registered that this file does not run; leaky stand-in runners show that the checks bite.
Runs with one torch thread; each runner trains 2 steps and acts for at most 3 actions.
"""
from __future__ import annotations

import dataclasses

import pytest

from methods.perception.detection import DETECTORS
from methods.runner import Runner, get_runner, known_methods
from tasks.base import Task
from tasks.demos import DemoSpec, record_demos
from tasks.env import BimanualEnv, PolicyView
from tasks.executor import Executor
from tasks.scene import BimanualScene
from tasks.types import ArmObs, CameraObs, Observation, Privileged

SIZE = 96          # the smallest image size at which the stand-in detector estimates the cabinet's yaw
CAMERAS = ("front",)
STAND_INS = {name for name, cls in DETECTORS.items() if cls.stand_in_fields}     # sim_mask, sim_box, ground_truth
GROUND_TRUTH_TYPES = (BimanualEnv, Task, BimanualScene, Executor, Privileged)

_VOXEL = dict(image_size=SIZE, cameras=CAMERAS, episode_length=2, steps=2, checkpoint_every=2, num_threads=1)
_JOINT = dict(steps=2, checkpoint_every=2, num_threads=1, log_every=1)
LEARNED = {
    "voxact_b": _VOXEL,
    "voxact_b_wo_sam": _VOXEL,
    "voxact_b_wo_acting_stabilizing": _VOXEL,
    "voxact_b_wo_arm_id": _VOXEL,
    "voxact_b_wo_vlm": _VOXEL,
    "bimanual_peracts": _VOXEL,
    "act": _JOINT,
    "diffusion_policy": dict(_JOINT, inference_diffusion_steps=4),
    "diffusion_policy_transformer": dict(_JOINT, inference_diffusion_steps=4),
}
XFAIL: dict[str, str] = {}   # (was: voxact_b_wo_vlm tagged detector 'none' while its reset read sim_mask)
OBS_FIELDS = {"cameras", "arms", "timestep"}
PRIVILEGED_NAMES = ("object_position", "object_ids", "acting_arm", "goal", "privileged", "task", "scene")


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    spec = DemoSpec(task="open_drawer", num=2, image_size=SIZE, cameras=CAMERAS)
    return record_demos(spec, str(tmp_path_factory.mktemp("privileged_demos")), progress=False)


@pytest.fixture(scope="module")
def stand_in_counts_as_privileged() -> int:
    """How many ``env.privileged_reads`` one stand-in read costs (the channel may or may not go
    through the counted accessor): the allowance per stand-in read."""
    env = BimanualEnv("open_drawer", seed=0, cameras=CAMERAS, image_size=64)
    try:
        env.reset()
        before = env.privileged_reads
        env.stand_in.object_ids
        return env.privileged_reads - before
    finally:
        env.close()


def test_every_trainable_runner_is_checked():
    # this project's runners (another test file may have registered an external example runner)
    trainable = {m for m in known_methods() if get_runner(m).policies and get_runner(m).__module__.startswith("methods.")}
    assert trainable <= set(LEARNED), f"learned runners not run by this file: {sorted(trainable - set(LEARNED))}"


# ------------------------------------------------------------------------------------ checks
def _public_graph(root, depth: int = 4):
    """Every object reachable from ``root`` through public instance attributes (``vars`` and
    ``__slots__``, names without a leading underscore; containers walked), without calling
    properties: what a runner reaches by ordinary attribute access."""
    seen, out, todo = set(), [], [(root, "view", 0)]
    while todo:
        obj, path, d = todo.pop()
        if id(obj) in seen or d > depth:
            continue
        seen.add(id(obj))
        out.append((path, obj))
        if isinstance(obj, dict):
            todo += [(v, f"{path}[{k!r}]", d + 1) for k, v in obj.items()]
            continue
        if isinstance(obj, (list, tuple, set, frozenset)):
            todo += [(v, f"{path}[{i}]", d + 1) for i, v in enumerate(obj)]
            continue
        if isinstance(obj, (str, bytes, int, float, bool, type(None))):
            continue
        names = set(getattr(obj, "__dict__", {}))
        for klass in type(obj).__mro__:
            names |= set(getattr(klass, "__slots__", ()))
        for n in sorted(names):
            if n.startswith("_"):
                continue
            try:
                v = object.__getattribute__(obj, n)
            except AttributeError:
                continue
            todo.append((v, f"{path}.{n}", d + 1))
    return out


def _check_view(view) -> None:
    assert isinstance(view, PolicyView), f"reset got {type(view).__name__}, not a PolicyView"
    for name in ("task", "task_cls", "scene", "executor", "privileged", "privileged_reads", "env", "sim"):
        assert not hasattr(view, name), f"the policy view exposes {name!r}"
    for path, obj in _public_graph(view):
        assert not isinstance(obj, GROUND_TRUTH_TYPES), f"{path} reaches a {type(obj).__name__}"
    with pytest.raises(AttributeError):
        view.task = None               # nothing can be hung on it either


def _check_obs(obs) -> None:
    assert type(obs) is Observation, f"a policy got a {type(obs).__name__}"
    assert {f.name for f in dataclasses.fields(obs)} == OBS_FIELDS
    for name in PRIVILEGED_NAMES:
        assert not hasattr(obs, name), f"the observation carries {name!r}"
    assert set(obs.arms) == {"left", "right"}
    for a in obs.arms.values():
        assert type(a) is ArmObs
    for c in obs.cameras.values():
        assert type(c) is CameraObs


def run_checked(runner, env: BimanualEnv, allowance: int, seed: int = 88, max_steps: int = 3) -> tuple[dict, dict]:
    """One ``run_episode`` with ``reset`` / ``act`` wrapped: what they were given is checked, and
    the privileged reads during their calls are counted (``direct``: outside the stand-in channel;
    ``stand_in``: by field)."""
    log = {"reset": 0, "act": 0, "direct": 0, "stand_in": {}}

    def reads() -> tuple[int, dict]:
        return env.privileged_reads, dict(env.stand_in.reads)

    def account(before) -> None:
        p0, s0 = before
        p1, s1 = reads()
        new = {k: s1.get(k, 0) - s0.get(k, 0) for k in s1 if s1.get(k, 0) != s0.get(k, 0)}
        for k, n in new.items():
            log["stand_in"][k] = log["stand_in"].get(k, 0) + n
        log["direct"] += (p1 - p0) - allowance * sum(new.values())

    reset, act = runner.reset, runner.act

    def wrapped_reset(view, obs, info):
        _check_view(view)
        _check_obs(obs)
        assert info == {}, f"reset got info {info}"
        log["reset"] += 1
        before = reads()
        try:
            return reset(view, obs, info)
        finally:
            account(before)

    def wrapped_act(obs):
        _check_obs(obs)
        log["act"] += 1
        before = reads()
        try:
            return act(obs)
        finally:
            account(before)

    runner.reset, runner.act = wrapped_reset, wrapped_act
    try:
        res = runner.run_episode(env, seed=seed, max_steps=max_steps)
    finally:
        del runner.reset, runner.act
    return log, res


def check_log(method: str, runner, log: dict) -> None:
    assert log["reset"] == 1 and log["act"] >= 1
    assert log["direct"] == 0, f"{method} called env.privileged() {log['direct']} times outside the stand-in channel"
    detector = runner.tags().get("detector")
    if detector in STAND_INS:
        assert log["stand_in"], f"{method} is tagged with the stand-in {detector!r} but never read it"
        assert set(log["stand_in"]) <= set(DETECTORS[detector].stand_in_fields), (detector, log["stand_in"])
    else:
        assert not log["stand_in"], (f"{method} (detector tag {detector!r}) read simulator ground truth through "
                                     f"the stand-in channel: {log['stand_in']}")


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("method", [pytest.param(m, marks=pytest.mark.xfail(strict=True, reason=XFAIL[m]))
                                    if m in XFAIL else m for m in LEARNED])
def test_learned_runner_episode_touches_no_privileged_data(method, demo_file, tmp_path, stand_in_counts_as_privileged):
    R = get_runner(method)
    cfg = LEARNED[method]
    ck = R(cfg, profile="smoke").train([demo_file], str(tmp_path / "ckpt"), progress=False)
    runner = R(cfg, profile="smoke")
    runner.load({k: v[-1].path for k, v in ck.items()})
    env = BimanualEnv("open_drawer", cameras=CAMERAS, image_size=SIZE)
    try:
        log, res = run_checked(runner, env, stand_in_counts_as_privileged)
    finally:
        env.close()
    assert res.failure and isinstance(res.success, bool)
    check_log(method, runner, log)


@pytest.mark.integration
def test_voxposer_episode_touches_no_privileged_data(stand_in_counts_as_privileged):
    """VoxPoser (zero-shot, scripted language-model programs): no training, the same checks; its
    value maps read the scene through its detector, a stand-in unless local VLM weights are given."""
    runner = get_runner("voxposer")(profile="smoke")
    env = BimanualEnv("open_drawer", cameras=CAMERAS, image_size=SIZE)
    try:
        log, res = run_checked(runner, env, stand_in_counts_as_privileged)
    finally:
        env.close()
    assert res.failure and isinstance(res.success, bool)
    check_log("voxposer", runner, log)


# ------------------------------------------------------------------------------------ the checks bite
class _Leaky(Runner):
    """A runner that cheats in the ways the checks must catch (``how``)."""
    name = "test_leaky"

    def __init__(self, how: str):
        super().__init__()
        self.how = how

    def tags(self) -> dict:
        return {"detector": "sim_mask"} if self.how == "tagged_stand_in" else {}

    def reset(self, env, obs, info):
        if self.how in ("stand_in", "tagged_stand_in"):
            env.stand_in.object_ids                          # the channel, with or without the tag
        elif self.how == "private":
            env.stand_in._privileged.__self__.privileged()   # around the channel: the env behind it

    def act(self, obs):
        return None


@pytest.mark.parametrize("how,caught", [("stand_in", "stand-in channel"), ("private", "outside the stand-in"),
                                        ("tagged_stand_in", None), ("honest", None)])
def test_the_checks_catch_a_leaky_runner(how, caught, stand_in_counts_as_privileged):
    env = BimanualEnv("open_drawer", cameras=CAMERAS, image_size=64)
    try:
        runner = _Leaky(how)
        log, _ = run_checked(runner, env, stand_in_counts_as_privileged, max_steps=1)
        log["act"] = max(log["act"], 1)
        if caught is None:
            check_log(how, runner, log)
        else:
            with pytest.raises(AssertionError, match=caught):
                check_log(how, runner, log)
        # the old interface: the whole env, or an observation carrying ground truth, is refused
        with pytest.raises(AssertionError, match="PolicyView"):
            _check_view(env)

        @dataclasses.dataclass
        class OldObservation(Observation):
            object_position: object = None
        obs = env.observe()
        with pytest.raises(AssertionError):
            _check_obs(OldObservation(obs.cameras, obs.arms, obs.timestep, env.privileged().object_position))
    finally:
        env.close()


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("detector", ["learned", "learned_box"])
def test_a_learned_detector_episode_reads_no_stand_in(tmp_path, stand_in_counts_as_privileged, detector):
    """VoxPoser with ``detector: learned`` (a small network trained here on the training split's
    renders) or its box variant: its episode reads neither the stand-in channel nor anything else
    privileged, and its tags name the detector as no stand-in."""
    from methods.perception.learned import TrainSpec, train_detector
    train_detector(TrainSpec(task="open_drawer", episodes=1, every=1000, steps=60, image_size=SIZE, width=8,
                             batch_size=4), tmp_path / "det")
    runner = get_runner("voxposer")({"detector": detector, "detector_config": {"learned_path": str(tmp_path / "det")},
                                     "cameras": list(CAMERAS)}, profile="smoke")
    env = BimanualEnv("open_drawer", cameras=CAMERAS, image_size=SIZE)
    try:
        log, res = run_checked(runner, env, stand_in_counts_as_privileged)
    finally:
        env.close()
    assert isinstance(res.success, bool)
    tags = runner.tags()
    assert tags["detector"] == detector and "detector" not in tags["stand_ins"]
    assert tags["detector_training"]["episodes"] == 1 and tags["detector_training"]["images"] > 0
    check_log("voxposer", runner, log)
