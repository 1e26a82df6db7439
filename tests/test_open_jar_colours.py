"""The official colour variation (Open Jar's jar, Hand Over's cube), Open Jar's re-placement after
the roles at evaluation, and Open Jar's official success check, on the real simulators:

- colours: RLBench's 20, drawn per episode from the seed (same seed, same colour; all 20 come up),
  on a stream of their own (the layout's other draws are the same with ``colours="fixed"``; the
  drawer tasks have none), recorded in the demo file's variation and the reset's info, visible in
  the front camera's RGB on PyBullet and SAPIEN; a demo recorded with either colours differs in its
  RGB alone (Hand Over) or not at all (the drawer tasks);
- the re-placement: pending after ``reset`` with ``replace_after_roles``, ``step`` refuses to run
  until ``replace_after_roles()``, which moves the jar (seeded, scale and colour kept, the first
  placement recorded) while the roles stay; a runner chooses its roles on the first placement and
  is told of the move; about half the test jars then stand nearer the stabilizing arm; without the
  switch (the demos) nothing moves;
- success: the lid, attached on grasp and freed from its seat, counts inside the success region
  up to its edges and not beyond them; lifted straight up without the turn it succeeds (nothing
  but the region and the grasp on the bottle is required).
"""
from __future__ import annotations

import json
import os

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from methods.runner import Runner
from tasks.base import episode_seed
from tasks.colours import COLOUR_NAMES, COLOURS, colour_rgb, sample_colour
from tasks.demos import DemoSpec, record_demos
from tasks.env import BimanualEnv, run_expert
from tasks.hand_over_item import HandOverItem
from tasks.layout import nearer_arm
from tasks.open_drawer import OpenDrawer
from tasks.open_jar import SUCCESS_ABOVE, SUCCESS_RADIUS, SUCCESS_TOP, OpenJar
from tasks.put_item_in_drawer import PutItemInDrawer
from tests.test_tasks import SIMS


def _no_reach_check(monkeypatch, *classes):
    """The variation-field tests stub the (slow, IK) reach check; the env tests keep it."""
    for cls in classes:
        monkeypatch.setattr(cls, "feasible", classmethod(lambda c, v: True))


def _seed_with(colour: str, start: int = 0) -> int:
    return next(s for s in range(start, start + 10_000) if sample_colour(s) == colour)


# ============================================================================ colours
def test_the_twenty_rlbench_colours_in_order():
    assert len(COLOURS) == 20 and len(set(COLOUR_NAMES)) == 20
    assert COLOURS[0] == ("red", (1.0, 0.0, 0.0)) and COLOURS[-1] == ("white", (1.0, 1.0, 1.0))
    assert colour_rgb("azure") == (0.0, 0.5, 1.0) and COLOUR_NAMES.index("black") == 18
    with pytest.raises(ValueError, match="unknown colour"):
        colour_rgb("beige")


@pytest.mark.parametrize("cls", [OpenJar, HandOverItem])
def test_colour_is_drawn_per_episode_from_the_seed(cls, monkeypatch):
    _no_reach_check(monkeypatch, cls)
    seeds = range(200)
    got = [cls.sample_variation(s, "left").colour for s in seeds]
    assert got == [cls.sample_variation(s, "left").colour for s in seeds]      # seeded
    assert got == [sample_colour(s) for s in seeds]
    assert set(got) == set(COLOUR_NAMES)                  # uniform over the 20: all of them in 200 draws
    assert max(got.count(c) for c in COLOUR_NAMES) < 25
    # a stream of its own: the layout's draws are those of the fixed colours
    for s in range(20):
        a, b = cls.sample_variation(s, "left"), cls.sample_variation(s, "left", colours="fixed")
        assert b.colour == "" and (a.position, a.yaw, a.scale, a.draws) == (b.position, b.yaw, b.scale, b.draws)
    with pytest.raises(ValueError, match="colours: unknown mode"):
        cls.sample_variation(0, "left", colours="pastel")


def test_drawer_tasks_have_no_colour(monkeypatch):
    _no_reach_check(monkeypatch, OpenDrawer, PutItemInDrawer)
    for cls in (OpenDrawer, PutItemInDrawer):
        for s in range(5):
            a, b = cls.sample_variation(s, "left"), cls.sample_variation(s, "left", colours="fixed")
            assert a == b and a.colour == ""


def test_hand_over_appearances_need_the_fixed_colours(monkeypatch):
    _no_reach_check(monkeypatch, HandOverItem)
    with pytest.raises(ValueError, match="colours='fixed'"):
        HandOverItem.sample_variation(0, "left", appearance="blue")
    assert HandOverItem.sample_variation(0, "left", appearance="blue", colours="fixed").appearance == "blue"


def test_a_sweep_cannot_choose_hand_over_appearances(tmp_path):
    import copy

    from tests.test_harness_spec import BASE, err
    doc = copy.deepcopy(BASE)
    doc["grid"]["tasks"] = ["hand_over_item"]
    for app in ("blue", "random"):
        doc["grid"]["variations"] = [{"appearance": app}]
        assert err(tmp_path, doc).startswith("grid.variations[0].appearance: hand_over_item's appearances are"), app


def test_open_jar_appearances_keep_their_shape_under_the_colours(monkeypatch):
    """Open Jar's appearances are shapes (and lids): they combine with the colours."""
    _no_reach_check(monkeypatch, OpenJar)
    for app in OpenJar.appearances:
        v = OpenJar.sample_variation(3, "left", appearance=app)
        assert v.appearance == app and v.colour == sample_colour(3)


@pytest.mark.integration
def test_colour_recorded_in_the_demo_file_and_the_reset_info(tmp_path):
    spec = DemoSpec(task="open_jar", num=1, cameras=("front",), image_size=32)
    path = record_demos(spec, str(tmp_path), progress=False)
    with h5py.File(path, "r") as f:
        assert json.loads(f.attrs["variations"])["colours"] == "official"
        ep = f["episode_000"]
        seed = int(ep.attrs["seed"])
        assert json.loads(ep.attrs["variation"])["colour"] == sample_colour(seed)
    env = BimanualEnv("open_jar", seed=seed, acting_arm="left", cameras=("front",), image_size=32)
    try:
        _, info = env.reset()
        assert info["variation"]["colour"] == sample_colour(seed)
    finally:
        env.close()
    # the fixed colours are another file (the key names the switch only when it is not official)
    fixed = DemoSpec(task="open_jar", num=1, cameras=("front",), image_size=32, colours="fixed")
    assert fixed.filename() != spec.filename()
    assert DemoSpec(task="open_drawer").key() == DemoSpec(task="open_drawer", colours="official").key()


def _arrays(path: str) -> dict[str, bytes]:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()].tobytes()) if isinstance(obj, h5py.Dataset)
                     else None)
    return out


@pytest.mark.integration
@pytest.mark.parametrize("task", ["open_drawer", "hand_over_item"])
def test_the_colours_change_the_pixels_only(task, tmp_path):
    """The same demo recorded with the official and the fixed colours: Hand Over's differ in the
    RGB alone (the colour's own stream leaves the layout, the motion and every other array as they
    were); the drawer tasks' are identical."""
    got = {}
    for mode in ("official", "fixed"):
        spec = DemoSpec(task=task, num=1, cameras=("front",), image_size=32, colours=mode)
        got[mode] = _arrays(record_demos(spec, str(tmp_path / mode), progress=False))
    a, b = got["official"], got["fixed"]
    assert a.keys() == b.keys()
    differ = sorted(k for k in a if a[k] != b[k])
    assert differ == ([] if task == "open_drawer" else ["episode_000/cameras/front/rgb"]), differ


@pytest.mark.slow
@pytest.mark.parametrize("sim", SIMS)
@pytest.mark.parametrize("task", ["open_jar", "hand_over_item"])
def test_colour_is_visible_in_the_rgb(sim, task):
    """The object's pixels in the front camera take its colour's hue: red, lime and blue each show
    their own channel well above the other two; black is darker than white."""
    means = {}
    for colour in ("red", "lime", "blue", "black", "white"):
        seed = _seed_with(colour)
        env = BimanualEnv(task, seed=seed, acting_arm="left", cameras=("front",), image_size=128, sim=sim)
        try:
            obs, _ = env.reset()
            if sim == "sapien" and not env.scene.sim.renders:
                if os.environ.get("CI"):
                    raise AssertionError("SAPIEN cannot render here")
                pytest.skip("SAPIEN has no Vulkan device here")
            assert env.task.v.colour == colour
            body = env.task.jar if task == "open_jar" else env.task.cube
            cam = obs.cameras["front"]
            px = cam.rgb[cam.seg == body].astype(float)
            assert len(px) >= 10, f"{task}: the object covers {len(px)} pixels"
            means[colour] = px.mean(axis=0)
        finally:
            env.close()
    for colour, ch in (("red", 0), ("lime", 1), ("blue", 2)):
        m = means[colour]
        others = [m[i] for i in range(3) if i != ch]
        assert m[ch] > 1.5 * max(others) + 20, (colour, m.round(1))
    assert means["white"].sum() > means["black"].sum() + 150, (means["white"], means["black"])


# ============================================================================ re-placement
def test_replacement_is_seeded_keeps_scale_and_colour_and_ignores_the_nearest_arm_rule(monkeypatch):
    _no_reach_check(monkeypatch, OpenJar)
    nearer_stab = 0
    n = 60
    for i in range(n):
        arm = "left" if i < n // 2 else "right"
        v = OpenJar.sample_variation(episode_seed("test", i), arm)
        assert nearer_arm(v.position) == arm                        # the demos' rule: nearer the acting arm
        w = next(OpenJar.replacements(v))
        assert w == next(OpenJar.replacements(v))                   # seeded
        assert (w.scale, w.colour, w.acting_arm, w.appearance) == (v.scale, v.colour, v.acting_arm, v.appearance)
        assert w.position != v.position and -np.pi <= w.yaw <= np.pi
        assert w.extra["replaced"]["before"] == {"position": list(v.position), "yaw": v.yaw}
        assert w.extra["replaced"]["nearer"] == nearer_arm(w.position)
        nearer_stab += nearer_arm(w.position) != arm
    assert 0.3 < nearer_stab / n < 0.7, nearer_stab               # about half (official: no rule)
    assert list(OpenDrawer.replacements(OpenDrawer.sample_variation(0, "left"))) == []


@pytest.mark.integration
@pytest.mark.parametrize("sim", SIMS)
def test_env_replaces_the_jar_after_the_roles_only_when_asked(sim):
    seed = episode_seed("test", 3)
    kw = dict(seed=seed, acting_arm="left", cameras=("front",), image_size=32, sim=sim)
    env = BimanualEnv("open_jar", replace_after_roles=True, **kw)
    fixed = BimanualEnv("open_jar", **kw)
    try:
        obs, info = env.reset()
        first = env.task.jar_base()[:2].copy()
        assert env.pending_replacement and "replaced" not in info["variation"]["extra"]
        with pytest.raises(RuntimeError, match="replace_after_roles"):
            env.step({"left": None, "right": None})
        with pytest.raises(RuntimeError, match="replace_after_roles"):
            run_expert(env)
        obs, info = env.replace_after_roles()
        assert not env.pending_replacement and env.scene.timestep == 0
        now = env.task.jar_base()[:2]
        assert np.allclose(now, env.task.v.position, atol=5e-3) and np.linalg.norm(now - first) > 0.01
        assert info["variation"]["extra"]["replaced"]["before"]["position"] == pytest.approx(list(first), abs=5e-3)
        assert env.task.acting_arm == "left" and env.task.seat is not None     # the lid still on
        with pytest.raises(RuntimeError, match="no re-placement pending"):
            env.replace_after_roles()
        # the demos' env: nothing pending, the jar where the sampler put it
        fixed.reset()
        assert not fixed.pending_replacement
        assert np.allclose(fixed.task.jar_base()[:2], first, atol=5e-3)
        # a task without a re-placement never has one pending
        drawer = BimanualEnv("open_drawer", replace_after_roles=True, **{**kw, "seed": 0})
        drawer.reset()
        assert not drawer.pending_replacement
        drawer.close()
    finally:
        env.close()
        fixed.close()


class _RoleSpy(Runner):
    """Chooses no action; records where the stand-in saw the jar at ``reset`` and at ``replaced``."""
    name = "role_spy"

    def reset(self, env, obs, info) -> None:
        self.seen = [("reset", env.stand_in.object_position.copy())]

    def replaced(self, env, obs) -> None:
        self.seen.append(("replaced", env.stand_in.object_position.copy()))

    def act(self, obs):
        return None


@pytest.mark.integration
@pytest.mark.parametrize("mode", ["official", "fixed"])
def test_a_runner_chooses_its_roles_before_the_replacement(mode):
    from harness.evaluation.evaluate import evaluate
    spy = _RoleSpy({})
    res = evaluate(spy, "open_jar", 1, "test", cameras=("front",), image_size=32, progress=False,
                   jar_replacement=mode)
    assert res["jar_replacement"] == mode and res["per_episode"][0]["failure"] == "lid_on"
    if mode == "fixed":
        assert [k for k, _ in spy.seen] == ["reset"]
        return
    assert [k for k, _ in spy.seen] == ["reset", "replaced"]
    before, after = spy.seen[0][1], spy.seen[1][1]
    assert np.linalg.norm(before[:2] - after[:2]) > 0.01
    with pytest.raises(ValueError, match="jar_replacement"):
        evaluate(spy, "open_jar", 1, "test", progress=False, jar_replacement="moved")


# ============================================================================ success
@pytest.fixture(scope="module")
def opened_jar():
    """An Open Jar episode the expert has just succeeded in (PyBullet)."""
    env = BimanualEnv("open_jar", seed=0, acting_arm="left", cameras=("front",), image_size=32)
    env.reset()
    assert run_expert(env) == "success"
    yield env
    env.close()


@pytest.mark.integration
def test_success_region_edges(opened_jar):
    """The lid (attached to the acting hand, off its seat) moved about the jar's frame: inside up
    to the region's edges (its disc and its thickness overlapping the cylinder), outside beyond."""
    t = opened_jar.task
    assert t.seat is None and t.unmet() is None
    lp0, lq0 = t.sim.get_pose(t.lid)
    _, jq = t.sim.get_pose(t.jar)
    R = Rotation.from_quat(jq)
    rim_top = t.jar_base() + R.apply([0, 0, t.g.h + t.g.lid_h])   # the seated lid's top
    half = t.g.lid_h / 2

    def at(radial: float, above: float) -> str | None:
        """The lid's centre ``radial`` off the jar's axis and ``above`` the seated lid's top."""
        t.sim.set_pose(t.lid, rim_top + R.apply([radial, 0.0, above]), lq0)
        return t.unmet()

    try:
        reach = SUCCESS_RADIUS + t.g.lid_r
        assert at(0.0, SUCCESS_ABOVE - half + 0.002) is None          # the lid's top just in
        assert at(0.0, SUCCESS_ABOVE - half - 0.002) == "lid_outside"
        assert at(0.0, SUCCESS_TOP + half - 0.002) is None             # its bottom just in
        assert at(0.0, SUCCESS_TOP + half + 0.002) == "lid_outside"
        assert at(0.99 * reach, 0.1) is None
        assert at(1.01 * reach, 0.1) == "lid_outside"
        assert at(0.0, -half) == "lid_on"                              # back on its seat
    finally:
        t.sim.set_pose(t.lid, lp0, lq0)
    assert t.unmet() is None


@pytest.mark.integration
def test_lid_lifted_straight_up_without_the_turn_succeeds(monkeypatch):
    """Nothing requires the turn (official: the grasped lid is reparented to the hand)."""
    from tasks import open_jar
    monkeypatch.setattr(open_jar, "TWIST", 0.0)
    env = BimanualEnv("open_jar", seed=0, acting_arm="left", cameras=("front",), image_size=32)
    try:
        env.reset()
        t = env.task
        seated = []
        assert run_expert(env, on_step=lambda *_: seated.append(t.seat is not None)) == "success"
        assert seated[0] and not seated[-1]
        assert t.grasp_on_jar(t.stabilizing_arm) and t.lid_in_region()
    finally:
        env.close()


@pytest.mark.integration
def test_a_video_starts_from_the_replacement(tmp_path):
    """The video of an evaluated Open Jar episode starts where the episode does, after the
    re-placement (the settling steps in between are not frames): as many frames as without it."""
    from harness.evaluation.evaluate import evaluate
    from methods.scripted import NoopRunner
    frames = {}
    for mode in ("official", "fixed"):
        res = evaluate(NoopRunner({"steps": 4}), "open_jar", 1, "test", cameras=("front",), image_size=32,
                       progress=False, video_dir=str(tmp_path / mode), video_episodes=1, jar_replacement=mode)
        (v,) = res["videos"]
        assert os.path.isfile(v["video"])
        frames[mode] = v["frames"]
    assert frames["official"] == frames["fixed"] == 3, frames     # steps 0, 2 and 4
