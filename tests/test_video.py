"""Evaluation videos (harness/evaluation/video.py) and the training loops' TensorBoard logs: real episodes,
real ffmpeg (imageio-ffmpeg's binary, the MP4s decoded back), real TensorBoard event files."""
from __future__ import annotations

import csv
import json
import os

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from harness.evaluation.video import ARM_COLOURS, EpisodeFrames, compose, project, select_videos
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
    from harness.evaluation.evaluate import evaluate
    out = tmp_path_factory.mktemp("videos")
    runner = ProbeKeyframeRunner({"keyframes": 2})
    res = evaluate(runner, "open_drawer", 2, cameras=CAMS, image_size=32, progress=False,
                   video_dir=str(out), video_episodes=1)
    return res, out


def frames_at(steps: int, every: int) -> int:
    """Frames of an episode of ``steps`` control steps: the reset's, one every ``every`` steps, and
    the final state's when it falls between."""
    return 1 + steps // every + (steps % every != 0)


@pytest.mark.integration
def test_video_of_a_keyframe_episode(probe_eval):
    res, out = probe_eval
    assert [p["keyframes"] for p in res["per_episode"]] == [2, 2]
    (v,) = res["videos"]                         # K=1 of the 2 episodes: the first failure (both fail)
    assert not res["per_episode"][0]["success"] and v["episode"] == 0 and v["failure"] == res["per_episode"][0]["failure"]
    steps = res["per_episode"][0]["steps"]
    assert steps >= 8 and v["every"] == 2 and v["fps"] == 10.0           # 20 Hz control, a frame every 2 steps
    assert v["frames"] == frames_at(steps, 2)                          # through the motions, not one a keyframe
    assert v["replayed"] and v["replay_matches"]     # K < the episodes run: the kept one ran again, recorded
    reader = imageio.get_reader(v["video"])
    frames = [f for f in reader]
    assert len(frames) == v["frames"] and reader.get_meta_data()["fps"] == 10.0
    h, w = frames[0].shape[:2]
    assert h % 16 == 0 and w % 16 == 0 and w >= 3 * 192    # front + both wrist cameras, scaled up
    side = json.load(open(v["sidecar"]))
    assert side["video"] == os.path.basename(v["video"]) and side["success"] is False and side["every"] == 2
    assert not [f for f in os.listdir(out) if f.startswith(".tmp-")]      # written atomically
    assert not any(n.startswith("ep001") for n in os.listdir(out))        # the episode not kept: no files


@pytest.mark.integration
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


@pytest.mark.integration
def test_voxel_grid_per_prediction(probe_eval):
    res, _ = probe_eval
    (v,) = res["videos"]
    assert len(v["voxels"]) == 2 and all(p.endswith("_left.png") for p in v["voxels"])
    for p in v["voxels"]:
        assert Image.open(p).size[0] > 200
        g = np.load(p[:-4] + ".npz")
        assert g["occupied"].shape == (8, 8, 8) and g["occupied"].any() and g["rgb"].dtype == np.uint8


@pytest.fixture(scope="module")
def expert_eval(tmp_path_factory):
    """The scripted expert on Open Drawer: one episode without videos, then 3 episodes keeping
    K=1 video; every camera render and every keyframe motion counted (the real methods, wrapped)."""
    from harness.evaluation.evaluate import evaluate
    from harness.sweep.stages import make_runner
    from tasks.executor import Executor
    from tasks.scene import BimanualScene
    out = tmp_path_factory.mktemp("expert_videos")
    counts = {"render": 0, "keyframes": 0}
    render, keyframe = BimanualScene.render, Executor.execute_keyframe

    def counted_render(self, name):
        counts["render"] += 1
        return render(self, name)

    def counted_keyframe(self, *a, **kw):
        counts["keyframes"] += 1
        return keyframe(self, *a, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(BimanualScene, "render", counted_render)
        mp.setattr(Executor, "execute_keyframe", counted_keyframe)
        runner = make_runner("expert", "smoke", {})
        plain = evaluate(runner, "open_drawer", 1, cameras=CAMS, image_size=32, progress=False)
        plain_counts = dict(counts)
        counts.update(render=0, keyframes=0)
        res = evaluate(runner, "open_drawer", 3, cameras=CAMS, image_size=32, progress=False,
                       video_dir=str(out), video_episodes=1)
    return {"plain": plain, "plain_counts": plain_counts, "res": res, "counts": counts}


@pytest.mark.integration
@pytest.mark.slow
def test_an_expert_video_plays_through_each_motion(expert_eval):
    """The expert's Open Drawer episode: a frame every 2 control steps (not the 8 of its reset and
    7 keyframes), seconds of video, the picture changing from frame to frame as the arms move."""
    res, keyframes = expert_eval["res"], expert_eval["plain_counts"]["keyframes"]
    (v,) = res["videos"]
    ep = res["per_episode"][v["episode"]]
    assert ep["success"] and keyframes == 7
    assert v["frames"] == frames_at(ep["steps"], 2) and v["frames"] > 5 * (keyframes + 1)
    frames = np.stack([f for f in imageio.get_reader(v["video"])]).astype(np.int16)
    assert len(frames) == v["frames"] and len(frames) / v["fps"] >= 5.0      # seconds, not a slideshow
    # consecutive frames differ (the settling and gripper steps between motions change little)
    moved = np.abs(np.diff(frames, axis=0)).mean(axis=(1, 2, 3)) > 0.25
    assert moved.mean() > 0.65, moved
    # each arm's target of the motion in progress, drawn through the motion: the right (stabilizing)
    # arm's motions, then the left (acting) arm's; the last frame, the motion over, has none
    drawn = {arm: np.all(np.abs(frames - c) < 40, axis=-1).sum(axis=(1, 2)) > 20 for arm, c in ARM_COLOURS.items()}
    assert drawn["left"].sum() >= 10 and drawn["right"].sum() >= 10, {a: d.sum() for a, d in drawn.items()}
    assert np.argmax(drawn["right"]) < np.argmax(drawn["left"])
    assert not drawn["left"][-1] and not drawn["right"][-1]


@pytest.mark.integration
@pytest.mark.slow
def test_only_the_recorded_episodes_render(expert_eval):
    """The expert reads no camera: an evaluation without videos renders nothing; with K=1 of 3
    episodes, the renders are exactly the kept episode's frames (3 cameras each), made by its
    replay: the 3 evaluated episodes rendered nothing and had no hook."""
    assert expert_eval["plain_counts"]["render"] == 0
    res, counts = expert_eval["res"], expert_eval["counts"]
    (v,) = res["videos"]
    assert v["episode"] == 0 and v["replayed"] and v["replay_matches"]     # all succeed: the earliest
    assert counts["render"] == 3 * v["frames"]
    assert counts["keyframes"] == 4 * expert_eval["plain_counts"]["keyframes"]     # 3 episodes + 1 replay
    assert res["video_replay_s"] > 0 and res["video_write_s"] > 0


def test_env_watch_calls_its_observer_every_n_control_steps():
    from tasks.env import BimanualEnv
    env = BimanualEnv("open_drawer", cameras=("front",), image_size=16)
    seen = []
    try:
        env.watch(lambda scene: seen.append(scene.timestep), every=3)
        env.reset(seed=0)
        assert seen == []                        # the layout's settling steps are not the episode's
        for _ in range(7):
            env.scene.step_control()
        assert seen == [3, 6]
        env.reset(seed=1)                        # the next episodes too, counted from their reset
        for _ in range(3):
            env.scene.step_control()
        assert seen == [3, 6, 3]
        env.watch(None)
        for _ in range(6):
            env.scene.step_control()
        assert seen == [3, 6, 3]
        with pytest.raises(ValueError, match="every"):
            env.watch(print, every=0)
    finally:
        env.close()


def test_a_motion_that_fails_before_moving_keeps_its_target_on_the_frame():
    """A keyframe action whose plan fails (here an invalid quaternion) moves nothing: the episode's
    one frame still shows where the action aimed."""
    from harness.evaluation.video import RecordingEnv
    from methods.runner import EpisodeResult
    from tasks.env import BimanualEnv
    from tasks.types import PoseAction
    env = BimanualEnv("open_drawer", cameras=CAMS, image_size=32)
    try:
        rec = RecordingEnv(env, every=2)
        obs, _ = rec.reset(seed=0)
        target = np.asarray(obs.arms["left"].gripper_pose[:3]) + [0, 0, 0.03]
        *_, info = rec.step({"left": PoseAction(position=target, quaternion=[0.0, 0.0, 0.0, 2.0], gripper_open=True)})
        assert info["failure"] == "invalid_action" and env.scene.timestep == 0
        ep = rec.finish(0, EpisodeResult(seed=0, acting_arm="left", success=False, failure="invalid_action", steps=0))
        rec.stop()
    finally:
        env.close()
    assert len(ep.frames) == 1 and np.allclose(ep.targets[0]["left"], target)
    img = compose(ep, 0).astype(int)
    assert np.all(np.abs(img - ARM_COLOURS["left"]) < 30, axis=-1).sum() > 20


def _episode(index: int, success: bool) -> EpisodeFrames:
    img = np.zeros((16, 16, 3), np.uint8)
    return EpisodeFrames(index=index, seed=index, acting_arm="left", success=success,
                         failure="success" if success else "drawer_not_open", frames=[{"front": img}],
                         cams=[(np.eye(3), np.eye(4))], targets=[{}])


def test_videos_kept_are_failures_first_then_the_earliest():
    def kept(outcomes, k):
        return [e["episode"] for e in select_videos([{"episode": i, "success": ok} for i, ok in enumerate(outcomes)], k)[0]]
    assert kept([True, True, False, True, False, False], 2) == [2, 4]
    assert kept([True, False, True, True], 3) == [0, 1, 2]
    k, dropped = select_videos([{"episode": i, "success": ok} for i, ok in enumerate([True, False, True])], 2)
    assert [e["episode"] for e in k] == [0, 1] and [e["episode"] for e in dropped] == [2]
    assert compose(_episode(0, True), 0).shape == (192, 192, 3)


@pytest.mark.integration
def test_eval_command_writes_videos(tmp_path, capsys):
    from harness.cli import main
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--episodes", "2", "--image-size", "32",
                 "--video", str(tmp_path), "--video-episodes", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert len(res["videos"]) == 1 and os.path.isfile(res["videos"][0]["video"])
    # noop steps the scene itself (40 control steps): the hook sees those too, a frame every 2
    assert res["videos"][0]["frames"] == frames_at(40, 2) and res["videos"][0]["fps"] == 10.0
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--episodes", "1", "--image-size", "32",
                 "--video", str(tmp_path / "every4"), "--video-every", "4", "--json"]) == 0
    (v,) = json.loads(capsys.readouterr().out)["videos"]
    assert v["frames"] == frames_at(40, 4) and v["fps"] == 5.0 and v["every"] == 4 and "replayed" not in v
    assert main(["eval", "--task", "open_drawer", "--method", "noop", "--episodes", "1",
                 "--video", str(tmp_path), "--video-every", "0"]) == 2
    assert "--video-every" in capsys.readouterr().err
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
    rows = list(csv.DictReader(open(tmp_path / "policy_train_log.csv")))
    assert [s for s, _ in sc["loss/loss"]] == [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5]
    assert np.allclose([x for _, x in sc["loss/loss"]], [float(r["loss"]) for r in rows], rtol=1e-5)
    assert np.allclose([x for _, x in sc["lr"]], 1e-3)


@pytest.mark.integration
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
