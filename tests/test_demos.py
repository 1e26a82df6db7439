"""Tests of the demonstration recorder ``tasks.demos`` on the real simulator: determinism, the
documented HDF5 schema (3), the official order (one arm at a time, the stabilizing arm first) and
starting-state noise, load_episode, refusal of other schema versions (one line), the cache key,
atomic writing (a killed run leaves no complete-looking file). Two hand_over_item demos at 64x64
per recording (and two front-camera open_drawer demos for the start noise) keep this file short."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tasks.atomic import TMP_PREFIX
from tasks.colours import sample_colour
from tasks.demos import SCHEMA_VERSION, DemoSpec, SchemaError, check_schema, load_episode, record_demos
from tasks.env import BimanualEnv
from tasks.hand_over_item import HandOverItem
from tasks.scene import CAMERA_NAMES, CONTROL_HZ
from tasks.types import ARMS
from tests.waits import SUBPROCESS_WAIT_S

REPO = Path(__file__).resolve().parents[1]
SPEC = DemoSpec(task="hand_over_item", num=2, image_size=64)


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("demos_a")
    return record_demos(SPEC, str(out), progress=False)


def _datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    out = {}
    f.visititems(lambda name, obj: out.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
    return out


def _attrs(f: h5py.File) -> dict[str, dict]:
    out = {"/": dict(f.attrs)}
    f.visititems(lambda name, obj: out.__setitem__(name, dict(obj.attrs)))
    return out


# ============================================================================ 2. determinism
@pytest.mark.integration
@pytest.mark.slow
def test_same_spec_writes_identical_arrays(demo_file, tmp_path):
    other = record_demos(SPEC, str(tmp_path / "demos_b"), progress=False)
    assert other != demo_file and os.path.basename(other) == os.path.basename(demo_file)
    with h5py.File(demo_file, "r") as fa, h5py.File(other, "r") as fb:
        da, db = _datasets(fa), _datasets(fb)
        assert sorted(da) == sorted(db) and len(da) > 0
        for name in da:
            a, b = da[name][()], db[name][()]
            assert a.dtype == b.dtype and np.array_equal(a, b), f"{name} differs between two recordings"
        aa, ab = _attrs(fa), _attrs(fb)
        assert aa.keys() == ab.keys()
        for k in aa:
            assert aa[k].keys() == ab[k].keys(), k
            for key in aa[k]:
                assert np.array_equal(aa[k][key], ab[k][key]), f"{k} attr {key} differs"


# ============================================================================ 3. schema
@pytest.mark.integration
def test_hdf5_schema(demo_file):
    folder = os.path.dirname(demo_file)
    assert os.path.basename(demo_file) == SPEC.filename()
    assert os.listdir(folder) == [SPEC.filename()], "a temporary file (or something else) was left behind"
    s = SPEC.image_size
    with h5py.File(demo_file, "r") as f:
        a = f.attrs
        for key in ("schema_version", "task", "split", "num", "seed", "variations", "cameras", "control_hz",
                    "image_size", "retries", "episodes"):
            assert key in a, f"root attr {key} missing"
        assert a["schema_version"] == SCHEMA_VERSION == 4 and a["sim"] == "pybullet"
        assert a["task"] == "hand_over_item" and a["split"] == "train"
        assert a["num"] == a["episodes"] == 2 and a["retries"] >= 0 and a["seed"] == -1
        assert a["control_hz"] == CONTROL_HZ and a["image_size"] == s
        assert json.loads(a["cameras"]) == list(CAMERA_NAMES)
        assert json.loads(a["variations"]) == {"fas": False, "nsv": False, "appearance": None, "spawn": "official",
                                               "colours": "official"}
        assert sorted(f.keys()) == ["episode_000", "episode_001"]
        for i, arm_expected in enumerate(("left", "right")):     # first half left-acting, second right
            ep = f[f"episode_{i:03d}"]
            T = int(ep.attrs["steps"])
            assert T > 20
            assert ep.attrs["acting_arm"] == arm_expected
            assert ep.attrs["goal"] == HandOverItem.goal_for(arm_expected)
            var = json.loads(ep.attrs["variation"])
            assert var["seed"] == ep.attrs["seed"] and var["acting_arm"] == arm_expected
            assert var["colour"] == sample_colour(int(ep.attrs["seed"]))      # the cube's, per episode
            assert sorted(ep.keys()) == ["actions", "arms", "cameras", "keyframes", "object_ids", "object_position"]
            assert sorted(ep["cameras"].keys()) == sorted(CAMERA_NAMES)
            for c in CAMERA_NAMES:
                g = ep[f"cameras/{c}"]
                for name, shape, dtype in (("rgb", (T, s, s, 3), np.uint8), ("depth", (T, s, s), np.float32),
                                           ("seg", (T, s, s), np.int16), ("intrinsics", (3, 3), np.float64),
                                           ("extrinsics", (T, 4, 4), np.float64)):
                    assert g[name].shape == shape and g[name].dtype == dtype, f"{c}/{name}"
                ext = g["extrinsics"][()]
                R = ext[:, :3, :3]
                assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-8)
                assert np.allclose(ext[:, 3], [0, 0, 0, 1])
                assert np.all(g["depth"][()] >= 0) and g["seg"][()].min() >= -1
            block = int(ep["object_ids"].attrs["block"])
            assert dict(ep["object_ids"].attrs) == {"block": block}
            assert np.any(ep["cameras/front/seg"][0] == block), "the front camera does not see the block"
            for arm in ARMS:
                g = ep[f"arms/{arm}"]
                for name, shape in (("joint_positions", (T, 7)), ("joint_velocities", (T, 7)),
                                    ("gripper_open", (T,)), ("gripper_pose", (T, 7)), ("finger_positions", (T, 2))):
                    assert g[name].shape == shape and g[name].dtype == np.float64, f"arms/{arm}/{name}"
                assert np.allclose(np.linalg.norm(g["gripper_pose"][:, 3:], axis=1), 1.0, atol=1e-6)
                assert set(np.unique(g["gripper_open"][()])) <= {0.0, 1.0}
                act = ep[f"actions/{arm}"]
                assert act["joint_positions"].shape == (T, 7) and act["gripper_open"].shape == (T,)
                assert act["collide"].shape == (T,) and act["collide"].dtype == bool and act["collide"][()].any()
                kf = ep[f"keyframes/{arm}"][()]
                assert kf.dtype == np.int64 and kf.ndim == 1 and len(kf) >= 1
                assert np.all(np.diff(kf) > 0), "keyframes not strictly increasing"
                assert kf[0] >= 1 and kf[-1] == T - 1
                # every gripper change is a keyframe (PerAct's rule; one at T-2 is dropped for T-1)
                grip = g["gripper_open"][()]
                changes = [t for t in range(1, T) if grip[t] != grip[t - 1] and t != T - 2]
                assert set(changes) <= set(kf.tolist()), (arm, changes, kf)
            # official roles: the stabilizing arm picks the cube up and lets go of it (its gripper
            # closes and opens again), the acting arm takes it and keeps it (closes once)
            stab = "right" if arm_expected == "left" else "left"

            def flips(arm):
                g = ep[f"arms/{arm}/gripper_open"][()]
                return [t for t in range(1, T) if g[t] != g[t - 1]]
            assert len(flips(stab)) == 2 and len(flips(arm_expected)) == 1
            assert flips(stab)[0] < flips(arm_expected)[0] < flips(stab)[1]
            op = ep["object_position"]
            assert op.shape == (T, 3) and op.dtype == np.float64
            assert op[-1, 2] > op[0, 2] + 0.1, "the block was not lifted"


@pytest.mark.integration
def test_load_episode_round_trip(demo_file):
    def compare(loaded: dict, g: h5py.Group, where: str):
        keys = set(loaded) - {"attrs"}
        assert keys == set(g.keys()), where
        if g.attrs:
            assert loaded["attrs"].keys() == g.attrs.keys(), where
            for k, v in g.attrs.items():
                assert np.array_equal(loaded["attrs"][k], v), f"{where} attr {k}"
        for k in keys:
            if isinstance(g[k], h5py.Group):
                compare(loaded[k], g[k], f"{where}/{k}")
            else:
                arr = g[k][()]
                assert loaded[k].dtype == arr.dtype and np.array_equal(loaded[k], arr), f"{where}/{k}"

    with h5py.File(demo_file, "r") as f:
        for i in range(2):
            ep = load_episode(demo_file, i)
            compare(ep, f[f"episode_{i:03d}"], f"episode_{i:03d}")
            assert ep["attrs"]["steps"] == ep["arms"]["left"]["joint_positions"].shape[0]
    with pytest.raises(KeyError):
        load_episode(demo_file, 2)


@pytest.mark.integration
def test_existing_file_is_reused_and_bad_num(demo_file):
    # reused, not recorded again: a new recording would be a new file renamed over it (another inode)
    before = os.stat(demo_file)
    assert record_demos(SPEC, os.path.dirname(demo_file), progress=False) == demo_file
    after = os.stat(demo_file)
    assert (after.st_ino, after.st_mtime_ns, after.st_size) == (before.st_ino, before.st_mtime_ns, before.st_size)
    with pytest.raises(ValueError, match="num"):
        record_demos(DemoSpec(task="hand_over_item", num=0), os.path.dirname(demo_file))


# ============================================================================ 3b. official order and noise
DRAWER_SPEC = DemoSpec(task="open_drawer", num=2, image_size=64, cameras=("front",))


@pytest.fixture(scope="module")
def drawer_file(tmp_path_factory) -> str:
    return record_demos(DRAWER_SPEC, str(tmp_path_factory.mktemp("demos_drawer")), progress=False)


def _moving(q: np.ndarray, tol: float = 0.005) -> np.ndarray:
    """(T,) whether the arm moved more than ``tol`` rad on some joint since the previous frame."""
    return np.r_[False, np.abs(np.diff(q, axis=0)).max(axis=1) > tol]


@pytest.mark.integration
@pytest.mark.parametrize("which", ["hand_over_item", "open_drawer"])
def test_recorded_arms_move_one_at_a_time_stabilizing_first(which, demo_file, drawer_file):
    """Official demos: all the stabilizing arm's waypoints, then the acting arm's. In the recording
    no frame has both arms moving, the acting arm stands still until the stabilizing arm is done with
    its first waypoints, and both do move."""
    path = demo_file if which == "hand_over_item" else drawer_file
    with h5py.File(path, "r") as f:
        for name in f:
            ep = f[name]
            A = ep.attrs["acting_arm"]
            S = "right" if A == "left" else "left"
            ma, ms = (_moving(ep[f"arms/{a}/joint_positions"][()]) for a in (A, S))
            assert ma.any() and ms.any()
            assert not np.any(ma & ms), f"{name}: both arms move at frames {np.nonzero(ma & ms)[0]}"
            first_a, first_s = np.argmax(ma), np.argmax(ms)
            assert first_s < first_a
            g = ep[f"arms/{S}/gripper_open"][()]
            assert (g[:first_a] == 0.0).any(), "the acting arm moved before the stabilizing gripper closed"


@pytest.mark.integration
def test_start_noise_is_the_official_offset(drawer_file, demo_file):
    """Before the first recorded frame each arm moved (unrecorded) from HOME to HOME plus the task's
    starting-state offset, drawn from the episode's seed: open_drawer both arms xy U(+-0.02) with x
    and y sharing one draw, z U(+-0.0175); hand_over_item no noise (official)."""
    for path, task in ((drawer_file, "open_drawer"), (demo_file, "hand_over_item")):
        with h5py.File(path, "r") as f:
            seen = []
            for name in f:
                ep = f[name]
                seed, arm = int(ep.attrs["seed"]), str(ep.attrs["acting_arm"])
                env = BimanualEnv(task, seed=seed, acting_arm=arm, cameras=("front",), image_size=64)
                try:
                    env.reset()
                    home = {a: env.scene.grasp_pose(a)[0] for a in ARMS}
                    offsets = env.task.start_noise(np.random.default_rng([seed, 7]))
                finally:
                    env.close()
                if task == "hand_over_item":
                    assert offsets == {}
                else:
                    assert set(offsets) == set(ARMS)
                for a in ARMS:
                    d = np.asarray(offsets.get(a, np.zeros(3)))
                    if task == "open_drawer":
                        assert d[0] == d[1] and abs(d[0]) <= 0.02 and abs(d[2]) <= 0.0175
                    p0 = ep[f"arms/{a}/gripper_pose"][0, :3]
                    np.testing.assert_allclose(p0, home[a] + d, atol=4e-3, err_msg=f"{task} {name} {a}")
                    seen.append(d)
            if task == "open_drawer":
                assert max(np.linalg.norm(d) for d in seen) > 0.005, "no start noise in the demos"


# ============================================================================ 3c. schema refusal, cache key
@pytest.mark.integration
def test_other_schema_versions_are_refused_with_one_line(demo_file, tmp_path):
    import shutil
    for version in (2, None):
        old = tmp_path / f"old_{version}.h5"
        shutil.copy(demo_file, old)
        with h5py.File(old, "a") as f:
            if version is None:
                del f.attrs["schema_version"]
            else:
                f.attrs["schema_version"] = version
        with h5py.File(old, "r") as f:
            with pytest.raises(SchemaError) as e:
                check_schema(f, str(old))
        msg = str(e.value)
        assert "\n" not in msg and str(old) in msg and f"schema {SCHEMA_VERSION}" in msg
        assert (f"schema {version}" if version is not None else "schema -1") in msg
        with pytest.raises(SchemaError):
            load_episode(str(old), 0)
        # the methods' readers refuse it too
        from methods.joint_chunk.common import load_joint_demos
        with pytest.raises(SchemaError):
            load_joint_demos([str(old)], ("front",), 32)
    with h5py.File(demo_file, "r") as f:
        check_schema(f)                        # the current schema passes


def test_demo_cache_key_names_schema_task_version_and_spawn(monkeypatch):
    import tasks.demos as demos
    base = SPEC.key()
    assert DemoSpec(task="hand_over_item", num=2, image_size=64, spawn="reduced").key() != base
    monkeypatch.setattr(HandOverItem, "version", HandOverItem.version + 1)
    assert SPEC.key() != base
    monkeypatch.undo()
    monkeypatch.setattr(demos, "SCHEMA_VERSION", SCHEMA_VERSION + 1)
    assert SPEC.key() != base
    monkeypatch.undo()
    assert SPEC.key() == base and base in SPEC.filename()


# ============================================================================ 4. killed run
@pytest.mark.integration
def test_killed_run_leaves_no_complete_looking_file(tmp_path):
    out = tmp_path / "out"
    spec = DemoSpec(task="hand_over_item", num=3, image_size=64)
    code = ("import sys; from tasks.demos import DemoSpec, record_demos; "
            "record_demos(DemoSpec(task='hand_over_item', num=3, image_size=64), sys.argv[1], progress=False)")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               TMPDIR=str(tmp_path))     # the asset cache a killed process cannot clean up lands here
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + SUBPROCESS_WAIT_S
        while not (out.is_dir() and any(p.name.startswith(TMP_PREFIX) for p in out.iterdir())):
            assert proc.poll() is None, f"the recorder exited early: {proc.stderr.read().decode()[-2000:]}"
            assert time.monotonic() < deadline, f"no {TMP_PREFIX} file appeared"
            time.sleep(0.05)
        time.sleep(0.5)           # the first episode is under way (one takes ~1 s; three take ~4 s)
        assert proc.poll() is None, "the recorder finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        proc.stderr.close()
    names = os.listdir(out)
    assert spec.filename() not in names
    assert all(n.startswith(TMP_PREFIX) for n in names), names
    for n in names:                  # whatever is left does not carry the completion attrs
        try:
            with h5py.File(out / n, "r") as f:
                assert "episodes" not in f.attrs and "retries" not in f.attrs
        except OSError:
            pass                     # unreadable: fine, it cannot pass for a complete file either


# ============================================================================ 6. versions follow the demos
@pytest.mark.integration
@pytest.mark.parametrize("task", ["open_jar", "open_drawer", "put_item_in_drawer", "hand_over_item"])
def test_a_task_version_moves_exactly_when_its_demos_change(task):
    """The expert's demo of each task against its stored fingerprint (tests/demo_fingerprints.py):
    the same demos at the same task version pass; demos that changed while the version stayed fail
    (cached demos and the trainings on them would be reused though they are stale), and so does a
    version that moved without new fingerprints (``python -m tests.demo_fingerprints --write``
    stores them, and refuses a version that moved with the demos unchanged)."""
    from tests.demo_fingerprints import differences, fingerprint, load
    stored, now = load()[task], fingerprint(task)
    assert stored["schema"] == now["schema"] and stored["version"] == now["version"], (
        f"{task} is at version {now['version']} (schema {now['schema']}); its stored fingerprint at "
        f"{stored['version']} (schema {stored['schema']}): run `python -m tests.demo_fingerprints --write`")
    diffs = differences(stored, now)
    assert not diffs, (f"{task}'s demos changed ({', '.join(diffs)}) at the same version {now['version']}: "
                       "bump the task's version, then `python -m tests.demo_fingerprints --write`")
    # the comparison bites: a millimetre-scale shift of one joint target, another gripper command
    moved = json.loads(json.dumps(now))
    moved["joint_targets"]["left"][0][0] += 0.01
    assert differences(stored, moved) == ["joint_targets"]
    flipped = json.loads(json.dumps(now))
    flipped["gripper_open"]["right"][-1] = 1 - flipped["gripper_open"]["right"][-1]
    assert differences(stored, flipped) == ["gripper_open"]
