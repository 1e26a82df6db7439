"""Evaluation videos (harness/video.py) and the training loops' TensorBoard logs: real episodes,
real ffmpeg (imageio-ffmpeg's binary), real TensorBoard event files."""
from __future__ import annotations

import csv
import json
import os

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from harness.video import ARM_COLOURS, EpisodeFrames, VideoKeeper, compose, project, select_videos
from tests.video_helpers import ProbeKeyframeRunner

CAMS = ("front", "left_wrist", "right_wrist")


def test_project_inverts_the_perception_back_projection():
    """A pixel lifted to the world by perception's back-projection projects back onto itself."""
    from methods.perception.detection import front_points
    from tasks.env import BimanualEnv
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left", cameras=("front",), image_size=32)
    try:
        obs, _ = env.reset()
        cam = obs.cameras["front"]
        pts, valid = front_points(cam)
        px = np.argwhere(valid)
        assert len(px) > 100
        for v, u in px[np.linspace(0, len(px) - 1, 5).astype(int)]:
            got = project(cam.intrinsics, cam.extrinsics, pts[v, u])
            assert got is not None and np.allclose(got, (u, v), atol=1e-6), (got, (u, v))
    finally:
        env.close()


@pytest.fixture(scope="module")
def probe_eval(tmp_path_factory):
    from harness.evaluate import evaluate
    out = tmp_path_factory.mktemp("videos")
    runner = ProbeKeyframeRunner({"keyframes": 2})
    res = evaluate(runner, "open_drawer", 2, cameras=CAMS, image_size=32, progress=False,
                   video_dir=str(out), video_episodes=1)
    return res, out


def test_video_of_a_keyframe_episode(probe_eval):
    res, out = probe_eval
    assert [p["keyframes"] for p in res["per_episode"]] == [2, 2]
    (v,) = res["videos"]                         # K=1 of the 2 episodes: the first failure (both fail)
    assert not res["per_episode"][0]["success"] and v["episode"] == 0 and v["failure"] == res["per_episode"][0]["failure"]
    assert v["frames"] == 3 and v["fps"] == 2.0  # reset + one frame per keyframe motion
    frames = [f for f in imageio.get_reader(v["video"])]
    assert len(frames) == 3
    h, w = frames[0].shape[:2]
    assert h % 16 == 0 and w % 16 == 0 and w >= 3 * 192    # front + both wrist cameras, scaled up
    side = json.load(open(v["sidecar"]))
    assert side["video"] == os.path.basename(v["video"]) and side["success"] is False
    assert not [f for f in os.listdir(out) if f.startswith(".tmp-")]      # written atomically
    assert not any(n.startswith("ep001") for n in os.listdir(out))        # the episode not kept: no files


def test_frames_show_the_target_and_the_outcome(probe_eval):
    """The first frame has the left arm's keyframe target drawn where the target projects, and
    the failure text (red) in the top-left corner; the last frame (no action taken) has no target."""
    res, _ = probe_eval
    (v,) = res["videos"]
    first = np.asarray(Image.open(v["first"]).convert("RGB")).astype(int)
    last = np.asarray(Image.open(v["last"]).convert("RGB")).astype(int)
    blue = np.all(np.abs(first - ARM_COLOURS["left"]) < 30, axis=-1)
    assert blue.sum() > 20
    # where the target should be: the left gripper's pose + rise, projected with the front camera
    from tasks.env import BimanualEnv
    env = BimanualEnv("open_drawer", cameras=CAMS, image_size=32)
    try:
        obs, _ = env.reset(seed=v["seed"], options={"acting_arm": v["acting_arm"]})
        cam = obs.cameras["front"]
        target = np.asarray(obs.arms["left"].gripper_pose[:3]) + [0, 0, 0.03]
        u, vv = project(cam.intrinsics, cam.extrinsics, target)
    finally:
        env.close()
    k = 192 / 32
    ys, xs = np.nonzero(blue)
    assert abs(np.median(xs) - (u + 0.5) * k) < 6 and abs(np.median(ys) - (vv + 0.5) * k) < 6
    assert not np.all(np.abs(last - ARM_COLOURS["left"]) < 30, axis=-1).any()
    corner = first[:20, :120]
    assert ((corner[..., 0] > 200) & (corner[..., 1] < 120)).sum() > 10    # the red failure cause


def test_voxel_grid_per_prediction(probe_eval):
    res, _ = probe_eval
    (v,) = res["videos"]
    assert len(v["voxels"]) == 2 and all(p.endswith("_left.png") for p in v["voxels"])
    for p in v["voxels"]:
        assert Image.open(p).size[0] > 200
        g = np.load(p[:-4] + ".npz")
        assert g["occupied"].shape == (8, 8, 8) and g["occupied"].any() and g["rgb"].dtype == np.uint8


def _episode(index: int, success: bool) -> EpisodeFrames:
    img = np.zeros((16, 16, 3), np.uint8)
    return EpisodeFrames(index=index, seed=index, acting_arm="left", success=success,
                         failure="success" if success else "drawer_not_open", frames=[{"front": img}],
                         cams=[(np.eye(3), np.eye(4))], targets=[{}])


def test_keeper_keeps_failures_first_then_the_earliest():
    k = VideoKeeper(2)
    for i, ok in enumerate([True, True, False, True, False, False]):
        k.offer(_episode(i, ok))
    assert [e.index for e in k.episodes()] == [2, 4]
    k = VideoKeeper(3)
    for i, ok in enumerate([True, False, True, True]):
        k.offer(_episode(i, ok))
    assert [e.index for e in k.episodes()] == [0, 1, 2]
    kept, dropped = select_videos([{"episode": i, "success": ok} for i, ok in enumerate([True, False, True])], 2)
    assert [e["episode"] for e in kept] == [0, 1] and [e["episode"] for e in dropped] == [2]
    assert compose(_episode(0, True), 0).shape == (192, 192, 3)


def test_eval_command_writes_videos(tmp_path, capsys):
    from harness.cli import main
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--episodes", "2", "--image-size", "32",
                 "--video", str(tmp_path), "--video-episodes", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert len(res["videos"]) == 1 and os.path.isfile(res["videos"][0]["video"])
    assert res["videos"][0]["frames"] == 2          # noop steps the scene itself: first and last frame
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--episodes", "2",
                 "--video", str(tmp_path), "--video-episodes", "0"]) == 2
    assert "--video-episodes" in capsys.readouterr().err
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--video-episodes", "1"]) == 2


def _scalars(logdir: str) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(logdir)
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def test_shared_training_loop_writes_tensorboard(tmp_path):
    """ACT's and Diffusion Policy's loop: every logged loss term and the learning rate, as in the CSV."""
    runner = ProbeKeyframeRunner({"steps": 5})
    runner.train([], str(tmp_path), policy="policy")
    sc = _scalars(str(tmp_path / "tensorboard" / "policy"))
    assert set(sc) == {"loss/loss", "lr"}
    rows = list(csv.DictReader(open(tmp_path / "train_log.csv")))
    assert [s for s, _ in sc["loss/loss"]] == [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5]
    assert np.allclose([x for _, x in sc["loss/loss"]], [float(r["loss"]) for r in rows], rtol=1e-5)
    assert np.allclose([x for _, x in sc["lr"]], 1e-3)


def test_voxact_b_training_writes_tensorboard(tmp_path):
    """VoxAct-B's loop: every loss head, the translation error in voxels and the learning rate."""
    from methods.runner import get_runner
    from tasks.demos import DemoSpec, record_demos
    demos = record_demos(DemoSpec(task="open_drawer", num=1, image_size=32), str(tmp_path / "demos"), progress=False)
    runner = get_runner("voxact_b")({"steps": 2, "checkpoint_every": 2}, profile="smoke")
    runner.train([demos], str(tmp_path / "out"), policy="acting", progress=False)
    sc = _scalars(str(tmp_path / "out" / "tensorboard" / "acting"))
    heads = {f"loss/{h}" for h in ("total", "trans", "rot", "open", "collide", "arm_id")}
    assert set(sc) == heads | {"trans_err_voxels", "lr"}
    rows = list(csv.DictReader(open(tmp_path / "out" / "acting_train_log.csv")))
    assert [s for s, _ in sc["loss/total"]] == [int(r["step"]) for r in rows] == [2]
    assert np.isclose(sc["loss/total"][0][1], float(rows[0]["total"]), rtol=1e-3)
    assert np.isclose(sc["trans_err_voxels"][0][1], float(rows[0]["trans_err_voxels"]), atol=1e-3)
    assert np.isclose(sc["lr"][0][1], runner.config.lr)
