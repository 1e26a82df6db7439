"""Tests of the demonstration recorder ``tasks.demos`` on the real simulator: determinism, the
documented HDF5 schema, load_episode, atomic writing (a killed run leaves no complete-looking file).
Two hand_over_item demos at 64x64 per recording keep this file to a few seconds."""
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

from tasks.demos import SCHEMA_VERSION, DemoSpec, load_episode, record_demos
from tasks.hand_over_item import HandOverItem
from tasks.scene import CAMERA_NAMES, CONTROL_HZ
from tasks.types import ARMS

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
def test_hdf5_schema(demo_file):
    folder = os.path.dirname(demo_file)
    assert os.path.basename(demo_file) == SPEC.filename()
    assert os.listdir(folder) == [SPEC.filename()], "a .partial_ file (or something else) was left behind"
    s = SPEC.image_size
    with h5py.File(demo_file, "r") as f:
        a = f.attrs
        for key in ("schema_version", "task", "split", "num", "seed", "variations", "cameras", "control_hz",
                    "image_size", "retries", "episodes"):
            assert key in a, f"root attr {key} missing"
        assert a["schema_version"] == SCHEMA_VERSION and a["task"] == "hand_over_item" and a["split"] == "train"
        assert a["num"] == a["episodes"] == 2 and a["retries"] >= 0 and a["seed"] == -1
        assert a["control_hz"] == CONTROL_HZ and a["image_size"] == s
        assert json.loads(a["cameras"]) == list(CAMERA_NAMES)
        assert json.loads(a["variations"]) == {"fas": False, "nsv": False, "appearance": None}
        assert sorted(f.keys()) == ["episode_000", "episode_001"]
        for i, arm_expected in enumerate(("left", "right")):     # first half left-acting, second right
            ep = f[f"episode_{i:03d}"]
            T = int(ep.attrs["steps"])
            assert T > 20
            assert ep.attrs["acting_arm"] == arm_expected
            assert ep.attrs["goal"] == HandOverItem.goal_for(arm_expected)
            var = json.loads(ep.attrs["variation"])
            assert var["seed"] == ep.attrs["seed"] and var["acting_arm"] == arm_expected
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
            # the acting arm picks the block up and lets go: its gripper closes and opens again
            assert len([t for t in range(1, T) if ep[f"arms/{arm_expected}/gripper_open"][t]
                        != ep[f"arms/{arm_expected}/gripper_open"][t - 1]]) == 2
            op = ep["object_position"]
            assert op.shape == (T, 3) and op.dtype == np.float64
            assert op[-1, 2] > op[0, 2] + 0.1, "the block was not lifted"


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


def test_existing_file_is_reused_and_bad_num(demo_file):
    mtime = os.stat(demo_file).st_mtime_ns
    t0 = time.monotonic()
    assert record_demos(SPEC, os.path.dirname(demo_file), progress=False) == demo_file
    assert time.monotonic() - t0 < 1.0 and os.stat(demo_file).st_mtime_ns == mtime
    with pytest.raises(ValueError, match="num"):
        record_demos(DemoSpec(task="hand_over_item", num=0), os.path.dirname(demo_file))


# ============================================================================ 4. killed run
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
        deadline = time.monotonic() + 60
        while not (out.is_dir() and any(p.name.startswith(".partial_") for p in out.iterdir())):
            assert proc.poll() is None, f"the recorder exited early: {proc.stderr.read().decode()[-2000:]}"
            assert time.monotonic() < deadline, "no .partial_ file appeared"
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
    assert all(n.startswith(".partial_") for n in names), names
    for n in names:                  # whatever is left does not carry the completion attrs
        try:
            with h5py.File(out / n, "r") as f:
                assert "episodes" not in f.attrs and "retries" not in f.attrs
        except OSError:
            pass                     # unreadable: fine, it cannot pass for a complete file either
