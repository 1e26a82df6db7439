"""LeRobot export and import (harness/lerobot.py): two real smoke demos exported, loaded with
lerobot-dataset 0.4.4's own ``LeRobotDataset`` (in .venv-lerobot, `make lerobot-venv`: a
subprocess runs tests/lerobot/load_dataset.py there) and compared with the HDF5 frame for frame
(video within the codec's tolerance; states, actions, metadata exactly); imported back into demo
files and trained on (ACT, smoke); refusals of bad input; an evaluation's episodes exported."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from harness.lerobot import (CODEBASE_VERSION, LeRobotFormatError, action_names, check_features, export_demo_files,
                             frame_features, import_dataset, state_names)
from tasks.demos import DemoSpec, record_demos

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LEROBOT_PY = os.path.join(ROOT, ".venv-lerobot", "bin", "python")
LOADER = os.path.join(ROOT, "tests", "lerobot", "load_dataset.py")
SPEC = DemoSpec(task="open_drawer", num=2, image_size=64)        # every camera
# H.264 (yuv420p, CRF 18) of 64x64 renders: measured at 36-39 dB PSNR and ~1.4 grey levels mean error
MIN_PSNR_DB, MAX_MEAN_ERR = 30.0, 3.0


# ------------------------------------------------------------------ unit lane: the feature contract
def test_feature_names_and_contract():
    s, a = state_names(), action_names()
    assert len(s) == 48 and len(a) == 16 and len(set(s)) == 48
    assert s[:2] == ["left.joint_positions.0", "left.joint_positions.1"] and "right.gripper_pose.qw" in s
    assert a[7] == "left.gripper_open" and a[8] == "right.joint_positions.0"
    feats = frame_features(["front", "right_wrist"], 64, 20)
    info = {"codebase_version": CODEBASE_VERSION, "fps": 20, "features": feats}
    assert check_features(info, "d") == (["front", "right_wrist"], 64)
    # policies see what a robot has: no privileged or stand-in feature
    assert not any(w in k for k in feats for w in ("object", "seg", "depth", "privileged"))


@pytest.mark.parametrize("change, needle", [
    (lambda i: i.update(codebase_version="v2.1"), "codebase_version 'v2.1'"),
    (lambda i: i.update(fps=30), "fps 30"),
    (lambda i: i["features"]["observation.state"]["names"].__setitem__(3, "elbow"), "observation.state' name 3"),
    (lambda i: i["features"].pop("action"), "'action' missing"),
    (lambda i: i["features"]["action"].update(shape=[14]), "'action' is float32 [14]"),
    (lambda i: i["features"].update({"observation.images.top": i["features"]["observation.images.front"]}),
     "observation.images.top"),
    (lambda i: i["features"]["observation.images.front"].update(dtype="image"), "stored as images"),
])
def test_check_features_refuses_with_one_line(change, needle):
    info = {"codebase_version": CODEBASE_VERSION, "fps": 20, "features": frame_features(["front"], 64, 20)}
    change(info)
    with pytest.raises(LeRobotFormatError) as e:
        check_features(info, "DIR")
    assert needle in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------ real demos
@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    return record_demos(SPEC, str(tmp_path_factory.mktemp("lerobot_demos")), progress=False)


@pytest.fixture(scope="module")
def exported(demo_file, tmp_path_factory) -> tuple[str, dict]:
    out = str(tmp_path_factory.mktemp("lerobot_export") / "ds")
    return out, export_demo_files([demo_file], out)


def _episodes(path):
    with h5py.File(path, "r") as f:
        return [{"attrs": dict(f[k].attrs), "g": k} for k in sorted(f) if k.startswith("episode_")]


def _h5(path, group, name):
    with h5py.File(path, "r") as f:
        return f[group][name][()]


def _state(path, group):
    return np.concatenate([np.asarray(_h5(path, group, f"arms/{a}/{n}"), np.float64).reshape(-1, k)
                           for a in ("left", "right") for n, k in (("joint_positions", 7), ("joint_velocities", 7),
                                                                    ("gripper_open", 1), ("finger_positions", 2),
                                                                    ("gripper_pose", 7))], 1)


def _action(path, group):
    return np.concatenate([np.asarray(_h5(path, group, f"actions/{a}/{n}"), np.float64).reshape(-1, k)
                           for a in ("left", "right") for n, k in (("joint_positions", 7), ("gripper_open", 1))], 1)


def _video_close(src: np.ndarray, got: np.ndarray) -> None:
    """Decoded frames within the codec's tolerance of the recorded ones, and aligned: each frame
    nearer its own source frame than its neighbours' (where those differ)."""
    assert got.shape == src.shape and got.dtype == np.uint8
    d = src.astype(np.float64) - got.astype(np.float64)
    mse = (d ** 2).reshape(len(src), -1).mean(1)
    psnr = 10 * np.log10(255.0 ** 2 / np.maximum(mse, 1e-12))
    assert psnr.min() >= MIN_PSNR_DB, psnr.min()
    assert np.abs(d).mean() <= MAX_MEAN_ERR
    for t in range(1, len(src) - 1):
        for n in (t - 1, t + 1):
            if np.abs(src[n].astype(int) - src[t].astype(int)).mean() > 2 * MAX_MEAN_ERR:
                assert mse[t] < ((src[n].astype(np.float64) - got[t]) ** 2).mean()


@pytest.mark.integration
@pytest.mark.slow
def test_export_layout_and_card(exported, demo_file):
    out, summary = exported
    with open(os.path.join(out, "meta", "info.json")) as f:
        info = json.load(f)
    eps = _episodes(demo_file)
    T = sum(int(e["attrs"]["steps"]) for e in eps)
    assert summary["episodes"] == 2 and summary["frames"] == T == info["total_frames"]
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and info["splits"] == {"train": "0:2"}
    assert sorted(k for k in info["features"] if k.startswith("observation.images.")) == [
        "observation.images.front", "observation.images.left_wrist", "observation.images.right_wrist"]
    for c in ("front", "left_wrist", "right_wrist"):
        assert os.path.getsize(os.path.join(out, "videos", f"observation.images.{c}", "chunk-000", "file-000.mp4")) > 0
    with open(os.path.join(out, "README.md")) as f:
        card = f.read()
    from tasks.registry import get_task
    assert f"open_drawer (task version {get_task('open_drawer').version})" in card and "demo schema 4" in card
    assert card.startswith("---\n") and "LeRobot" in card
    assert summary["bytes"] == sum(os.path.getsize(os.path.join(d, n)) for d, _, ns in os.walk(out) for n in ns)
    assert not [n for n in os.listdir(os.path.dirname(out)) if n.startswith(".tmp-")]


@pytest.mark.integration
@pytest.mark.slow
def test_lerobot_dataset_loader_reads_the_export(exported, demo_file, tmp_path):
    """lerobot-dataset's own loader: every frame's video, state, action, index and task string,
    the episodes' metadata and an action-chunk (delta timestamps) query, against the HDF5."""
    if not os.path.isfile(LEROBOT_PY):
        if os.environ.get("CI"):
            pytest.fail(".venv-lerobot is missing (make lerobot-venv)")
        pytest.skip("the lerobot-dataset venv is not installed (make lerobot-venv)")
    out, _ = exported
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf"), HF_DATASETS_OFFLINE="1")
    env.pop("PYTHONPATH", None)
    r = subprocess.run([LEROBOT_PY, LOADER, out, str(tmp_path / "dump")], env=env, capture_output=True, text=True,
                       timeout=900)
    if r.returncode != 0 and "torchcodec" in r.stderr and "libav" in r.stderr and not os.environ.get("CI"):
        pytest.skip("torchcodec finds no FFmpeg libraries (make lerobot-venv installs them as root on Debian 12)")
    assert r.returncode == 0, r.stderr[-3000:]
    d = np.load(tmp_path / "dump.npz")
    with open(tmp_path / "dump.json") as f:
        meta = json.load(f)
    assert meta["versions"]["lerobot-dataset"] == "0.4.4" and meta["video_backend"] == "torchcodec"
    eps = _episodes(demo_file)
    T = [int(e["attrs"]["steps"]) for e in eps]
    assert meta["num_frames"] == sum(T) and meta["num_episodes"] == 2 and meta["fps"] == 20
    starts = np.cumsum([0, *T])
    for i, e in enumerate(eps):
        sl = slice(starts[i], starts[i + 1])
        np.testing.assert_array_equal(d["observation.state"][sl], _state(demo_file, e["g"]).astype(np.float32))
        np.testing.assert_array_equal(d["action"][sl], _action(demo_file, e["g"]).astype(np.float32))
        np.testing.assert_array_equal(d["action.collide"][sl], np.stack(
            [_h5(demo_file, e["g"], f"actions/{a}/collide") for a in ("left", "right")], 1))
        np.testing.assert_array_equal(d["frame_index"][sl], np.arange(T[i]))
        np.testing.assert_array_equal(d["episode_index"][sl], i)
        np.testing.assert_allclose(d["timestamp"][sl], np.arange(T[i]) / 20, atol=1e-6)
        for c in ("front", "left_wrist", "right_wrist"):
            _video_close(_h5(demo_file, e["g"], f"cameras/{c}/rgb"), d[f"observation.images.{c}"][sl])
        assert set(meta["frame_tasks"][sl]) == {e["attrs"]["goal"]}
        ep = meta["episodes"][i]
        assert (ep["episode_index"], ep["length"], ep["tasks"]) == (i, T[i], [e["attrs"]["goal"]])
        assert (ep["acting_arm"], ep["seed"], ep["task_name"], ep["split"], ep["sim"]) == (
            e["attrs"]["acting_arm"], int(e["attrs"]["seed"]), "open_drawer", "train", "pybullet")
        assert json.loads(ep["variation"]) == json.loads(e["attrs"]["variation"])
        assert ep["variation.scale"] == json.loads(e["attrs"]["variation"])["scale"]
        for a in ("left", "right"):
            assert ep[f"keyframes.{a}"] == _h5(demo_file, e["g"], f"keyframes/{a}").tolist()
    np.testing.assert_array_equal(d["index"], np.arange(sum(T)))
    assert sorted(meta["tasks"]) == sorted({e["attrs"]["goal"] for e in eps})
    assert {"observation.state", "action", "observation.images.front"} <= set(meta["stats"])
    assert {"min", "max", "mean", "std", "count"} <= set(meta["stats"]["action"])
    # ACT's query: the next 10 actions of frame 3, none padded
    np.testing.assert_array_equal(d["chunk.action"], d["action"][3:13])
    assert not d["chunk.action_is_pad"].any()


@pytest.mark.integration
@pytest.mark.slow
def test_import_back_and_train(exported, demo_file, tmp_path):
    """The dataset back into a demo file: arrays as exported, video within tolerance; ACT trains on
    it; a voxel method refuses it with one line (no depth, segmentation, object position)."""
    out, _ = exported
    got = import_dataset(out, str(tmp_path / "imported"))
    assert [(g["task"], g["split"], g["episodes"]) for g in got] == [("open_drawer", "train", 2)]
    path = got[0]["path"]
    src = _episodes(demo_file)
    with h5py.File(path, "r") as f:
        assert f.attrs["schema_version"] == 4 and f.attrs["source"] == "lerobot"
        assert json.loads(f.attrs["cameras"]) == ["front", "left_wrist", "right_wrist"] and f.attrs["image_size"] == 64
        assert "object_position" in json.loads(f.attrs["absent"])
        for i, e in enumerate(src):
            g = f[f"episode_{i:03d}"]
            for k in ("seed", "acting_arm", "goal", "variation", "steps"):
                assert g.attrs[k] == e["attrs"][k], k
            assert "object_position" not in g and "depth" not in g["cameras/front"]
            for a in ("left", "right"):
                for n in ("joint_positions", "joint_velocities", "gripper_open", "finger_positions", "gripper_pose"):
                    want = np.asarray(_h5(demo_file, e["g"], f"arms/{a}/{n}"))
                    np.testing.assert_array_equal(g[f"arms/{a}/{n}"][()], want.astype(np.float32).astype(np.float64))
                np.testing.assert_array_equal(g[f"actions/{a}/collide"][()], _h5(demo_file, e["g"], f"actions/{a}/collide"))
                np.testing.assert_array_equal(g[f"keyframes/{a}"][()], _h5(demo_file, e["g"], f"keyframes/{a}"))
            for c in ("front", "left_wrist", "right_wrist"):
                _video_close(_h5(demo_file, e["g"], f"cameras/{c}/rgb"), g[f"cameras/{c}/rgb"][()])
    from methods.act import ACTRunner
    runner = ACTRunner({"steps": 4, "checkpoint_every": 4, "batch_size": 4, "num_threads": 1}, profile="smoke")
    ckpts = runner.train([path], str(tmp_path / "act"), progress=False)
    assert [c.step for c in ckpts["policy"]] == [4] and os.path.isfile(ckpts["policy"][0].path)
    from methods.voxact_b.config import VoxActBConfig
    from methods.voxact_b.data import KeyframeDataset
    from tasks.demos import DemoContentError
    with pytest.raises(DemoContentError, match="holds no .*object_position"):
        KeyframeDataset([path], "acting", VoxActBConfig.from_profile("smoke"))


@pytest.mark.integration
@pytest.mark.slow
def test_refusals_write_nothing(exported, demo_file, tmp_path):
    out, _ = exported
    # an export that fails part-way (an episode without a camera) leaves neither the dataset nor a temporary folder
    bad = str(tmp_path / "bad.h5")
    shutil.copy(demo_file, bad)
    with h5py.File(bad, "a") as f:
        del f["episode_001/cameras/left_wrist"]
    target = tmp_path / "never"
    with pytest.raises(LeRobotFormatError, match="episode_001 has no camera 'left_wrist'"):
        export_demo_files([bad], str(target))
    assert not target.exists() and not [n for n in os.listdir(tmp_path) if n.startswith(".tmp-")]
    # a dataset whose features differ: one line, exit 2, no demo file
    other = tmp_path / "other"
    shutil.copytree(out, other)
    info = json.loads((other / "meta" / "info.json").read_text())
    info["features"]["action"]["names"][0] = "shoulder"
    (other / "meta" / "info.json").write_text(json.dumps(info))
    r = subprocess.run([sys.executable, "-m", "harness", "demos", "--from-lerobot", str(other), "--out",
                        str(tmp_path / "imp")], cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True,
                       text=True, timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert r.returncode == 2 and len(lines) == 1 and "feature 'action' name 0 is 'shoulder'" in lines[0], r.stderr
    assert not (tmp_path / "imp").exists() or not os.listdir(tmp_path / "imp")
    # the out folder must be absent or empty
    r = subprocess.run([sys.executable, "-m", "harness", "export", "--format", "lerobot", demo_file, "--out", out],
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "is not an empty folder" in r.stderr


@pytest.mark.integration
@pytest.mark.slow
def test_eval_episodes_export(tmp_path):
    """An evaluation's episodes, outcome included, as a dataset; the failures stay out of an import."""
    from harness.evaluation.evaluate import evaluate
    from methods.scripted import ExpertRunner, NoopRunner
    ds = str(tmp_path / "eval")
    res = evaluate(ExpertRunner({}), "open_drawer", 1, "test", cameras=("front",), image_size=32, progress=False,
                   export_dir=ds)
    assert res["lerobot"]["episodes"] == 1 and res["per_episode"][0]["success"]
    import pyarrow.parquet as pq
    ep = pq.read_table(os.path.join(ds, "meta", "episodes", "chunk-000", "file-000.parquet")).to_pylist()[0]
    assert (ep["method"], ep["success"], ep["failure"], ep["split"], ep["seed"]) == (
        "expert", True, "success", "test", res["per_episode"][0]["seed"])
    assert ep["length"] == res["per_episode"][0]["steps"] + 1      # the first frame, then one per control step
    failed = str(tmp_path / "noop")
    evaluate(NoopRunner({}), "open_drawer", 1, "test", cameras=("front",), image_size=32, progress=False,
             export_dir=failed)
    with pytest.raises(LeRobotFormatError, match="1 failed evaluation episodes left out"):
        import_dataset(failed, str(tmp_path / "imp"))
    assert import_dataset(ds, str(tmp_path / "imp"))[0]["split"] == "test"
