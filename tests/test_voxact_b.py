"""VoxAct-B, its ablations and Bimanual PerActs: real demos, real training, real rollouts (smoke)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from methods.checkpoint import CheckpointError
from methods.runner import get_runner
from methods.voxact_b.config import VoxActBConfig
from methods.voxact_b.data import KeyframeDataset
from methods.voxact_b.model import losses
from methods.voxact_b.runner import VoxelPolicy
from tasks.demos import DemoSpec, record_demos
from tasks.executor import MOTION_FAILURES

SIZE = 96   # the smallest image size at which the stand-in detector still estimates the cabinet's yaw


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    return record_demos(DemoSpec(task="open_drawer", num=2, image_size=SIZE), str(d), progress=False)


def _cfg(**kw) -> VoxActBConfig:
    return VoxActBConfig.from_profile("smoke", image_size=SIZE, **kw)


@pytest.mark.integration
def test_dataset_holds_keyframe_targets(demos):
    cfg = _cfg()
    for policy in ("acting", "stabilizing"):
        data = KeyframeDataset([demos], policy, cfg)
        b = data.batch(range(len(data)), rng=None)
        assert b["voxels"].shape == (len(data), 10, cfg.voxel_size, cfg.voxel_size, cfg.voxel_size)
        t = b["target"]
        assert int(t["trans"].max()) < cfg.voxel_size ** 3 and int(t["rot"].max()) < 72
        assert set(t["open"].tolist()) <= {0, 1} and set(t["collide"].tolist()) <= {0, 1}
        # demo 0 is left-acting, demo 1 right-acting: both arm IDs occur in each role's data
        assert set(b["arm_id"].tolist()) == {0, 1}
        # the keyframe index of each sample's target counts 0, 1, ... within a demo
        steps = b["step"].tolist()
        assert steps[0] == 0 and all(b2 - a2 in (0, 1) or b2 == 0 for a2, b2 in zip(steps, steps[1:]))
        with pytest.raises(ValueError, match="step"):
            VoxelPolicy(cfg)(b["voxels"][:1], b["proprio"][:1], b["goals"][:1], b["arm_id"][:1])
    # the expert's first motions are planned (collide) and its grasps are not: both labels occur
    acting = KeyframeDataset([demos], "acting", cfg)
    assert set(acting.batch(range(len(acting)), rng=None)["target"]["collide"].tolist()) == {0, 1}


@pytest.mark.integration
def test_augmentation_moves_grid_and_target_together(demos):
    cfg = _cfg(voxel_size=40)
    data = KeyframeDataset([demos], "acting", cfg)
    s = data.samples[3]
    # a marker point exactly at the target position, coloured pure red
    s.points = np.concatenate([s.points, s.target_pose[None, :3].astype(np.float32)])
    s.colours = np.concatenate([s.colours, np.array([[255, 0, 0]], np.uint8)])
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(8):
        pts, pose = data.augment(s, rng)
        moved += not np.allclose(pose[:3], s.target_pose[:3])
        # the marker is the last point; it must sit where the target went
        assert np.allclose(pts[-1], pose[:3], atol=1e-5)
        from methods.perception import point_to_voxel_index, voxelize
        grid = voxelize(torch.from_numpy(pts), torch.from_numpy(s.colours), s.bounds, cfg.voxel_size)
        i, j, k = point_to_voxel_index(pose[:3], s.bounds, cfg.voxel_size)
        assert grid[9, i, j, k] == 1.0            # occupancy channel of the target voxel
        assert grid[3, i, j, k] > 0.0             # it holds (at least part of) the red marker
    assert moved >= 6


@pytest.mark.integration
@pytest.mark.slow
def test_loss_decreases_and_overfits_two_demos(demos):
    torch.manual_seed(0)
    cfg = _cfg(voxel_size=20, stem_channels=8, token_dim=32, latents=32, latent_dim=32, aug_translation=0.0,
               aug_yaw_deg=0.0, dropout=0.0, optimizer="adam", lr=2e-3, trans_label_sigma=0.0)
    data = KeyframeDataset([demos], "acting", cfg)
    model = VoxelPolicy(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    b = data.batch(range(len(data)), rng=None)
    first = None
    for step in range(250):
        out = model(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
        ls = losses(out, b["target"])
        first = first if first is not None else ls["total"].item()
        opt.zero_grad()
        ls["total"].backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
    V = cfg.voxel_size
    pred, tgt = out["trans"].argmax(1), b["target"]["trans"]
    err = torch.stack([(pred // (V * V) - tgt // (V * V)), (pred // V % V - tgt // V % V), (pred % V - tgt % V)], 1)
    assert losses(out, b["target"])["total"].item() < 0.2 * first
    assert err.float().norm(dim=1).mean().item() < 0.5          # near-zero translation error (voxels)
    assert (out["open"].argmax(1) == b["target"]["open"]).float().mean() == 1.0
    # the keyframe-error diagnostic reads the same predictions in centimetres: within a voxel
    from methods.voxact_b.diagnose import keyframe_errors
    runner = get_runner("voxact_b")(cfg)
    runner.models["acting"] = model
    errs = keyframe_errors(runner, "acting", [demos])
    voxel_cm = 100 * float(b["bounds"][0].size.max()) / V
    assert errs.samples == len(data) and errs.summary()["open_accuracy"] == 1.0
    assert errs.translation_cm.mean() < voxel_cm and np.median(errs.translation_cm) < 0.87 * voxel_cm
    per = errs.summary()["per_keyframe"]      # the same errors, keyframe index by keyframe index
    assert [k["keyframe"] for k in per] == sorted({s.step for s in data.samples})
    assert sum(k["samples"] for k in per) == errs.samples


@pytest.mark.integration
@pytest.mark.slow
def test_train_checkpoint_roundtrip_and_rejections(demos, tmp_path):
    R = get_runner("voxact_b")
    r = R({"image_size": SIZE}, profile="smoke")
    ck = r.train([demos], str(tmp_path / "ckpt"), progress=False)
    assert set(ck) == {"acting", "stabilizing"}
    assert [c.step for c in ck["acting"]] == [3, 6]
    paths = {k: v[-1].path for k, v in ck.items()}
    a, b = R({"image_size": SIZE}), R({"image_size": SIZE})
    a.load(paths)
    b.load(paths)
    data = KeyframeDataset([demos], "acting", a.config)
    batch = data.batch([0, 1], rng=None)
    with torch.no_grad():
        oa = a.models["acting"](batch["voxels"], batch["proprio"], batch["goals"], batch["arm_id"], batch["step"])
        ob = b.models["acting"](batch["voxels"], batch["proprio"], batch["goals"], batch["arm_id"], batch["step"])
    for k in oa:
        assert torch.equal(oa[k], ob[k])
    # another method's checkpoint, a swapped policy, a corrupt file
    with pytest.raises(CheckpointError, match="belongs to method 'voxact_b'"):
        get_runner("voxact_b_wo_arm_id")({"image_size": SIZE}).load(paths)
    with pytest.raises(CheckpointError, match="policy"):
        R({"image_size": SIZE}).load({"acting": paths["stabilizing"], "stabilizing": paths["acting"]})
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError):
        R({"image_size": SIZE}).load({"acting": str(bad), "stabilizing": paths["stabilizing"]})
    # the training log a person can read
    log = (tmp_path / "ckpt" / "acting_train_log.csv").read_text().splitlines()
    assert log[0].startswith("step,total,trans,rot,open,collide,arm_id")
    # the keyframe-error command on the same checkpoint; a swapped policy's checkpoint -> exit 2, one line
    import json
    import subprocess
    import sys
    cmd = [sys.executable, "-m", "harness", "keyframe-error", demos, "--method", "voxact_b", "--policy", "acting",
           "--profile", "smoke", "--option", f"image_size={SIZE}", "--json", "--checkpoint"]
    ok = subprocess.run(cmd + [paths["acting"]], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout)
    assert summary["samples"] == len(data) and 0 <= summary["within_2cm"] <= 1
    assert sum(k["samples"] for k in summary["per_keyframe"]) == summary["samples"]
    bad_run = subprocess.run(cmd + [paths["stabilizing"]], capture_output=True, text=True)
    assert bad_run.returncode == 2 and bad_run.stdout == ""
    lines = [ln for ln in bad_run.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("error: --checkpoint:"), bad_run.stderr


@pytest.mark.parametrize("method", ["voxact_b", "voxact_b_wo_vlm", "voxact_b_wo_acting_stabilizing", "bimanual_peracts"])
def test_variants_configure_as_the_paper_says(method):
    r = get_runner(method)(profile="paper")
    c = r.config
    assert (c.latents, c.latent_dim, c.layers, c.lr, c.batch_size, c.steps, c.checkpoint_every) == \
        (2048, 512, 6, 5e-4, 1, 400_000, 10_000)
    assert c.voxel_size == (100 if method == "bimanual_peracts" else 50)
    assert c.crop == (method in ("voxact_b", "voxact_b_wo_acting_stabilizing"))
    assert r.policies == (("left", "right") if method in ("bimanual_peracts", "voxact_b_wo_acting_stabilizing")
                          else ("acting", "stabilizing"))


@pytest.mark.integration
@pytest.mark.parametrize("task", ["open_jar", "open_drawer", "put_item_in_drawer", "hand_over_item"])
def test_smoke_rollout_completes_on_each_task(task, tmp_path):
    from harness.evaluation.evaluate import evaluate
    d = record_demos(DemoSpec(task=task, num=1, image_size=SIZE, cameras=("front",)), str(tmp_path), progress=False)
    R = get_runner("voxact_b")
    cfg = {"image_size": SIZE, "cameras": ("front",), "episode_length": 2, "steps": 2, "checkpoint_every": 2}
    ck = R(cfg).train([d], str(tmp_path / "ck"), progress=False)
    r = R(cfg)
    r.load({k: v[-1].path for k, v in ck.items()})
    res = evaluate(r, task, 1, image_size=SIZE, cameras=("front",), progress=False)
    ep = res["per_episode"][0]
    # an untrained policy's target may be out of reach: the episode then ends with that cause
    assert res["episodes"] == 1 and ep["keyframes"] >= 1 and (ep["steps"] > 0 or ep["failure"] in MOTION_FAILURES)
    # 2 keyframes per arm, alternating stabilizing and acting, unless a failed motion ended it sooner
    assert r.turn == ep["keyframes"] and (r.turn == 4 or ep["failure"] in MOTION_FAILURES)


def test_rotation_bins_avoid_gimbal_lock_on_the_experts_grasps():
    """Horizontal grasps (handle, jar side, hand-over) have a vertical gripper x axis: PerAct's
    Euler bins are singular there (pitch +-90 degrees); VoxAct-B bins a frame turned 90 degrees
    about the gripper's z axis, so every grasp the experts use round-trips within one bin."""
    from scipy.spatial.transform import Rotation

    from methods.perception import quaternion_to_discrete_euler
    from methods.voxact_b.data import canonical_grasp, rotation_bins, rotation_from_bins
    from tasks.base import down_quat, gripper_quat
    rng = np.random.default_rng(0)
    grasps = []
    for yaw in rng.uniform(-np.pi, np.pi, 20):
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        side = np.array([-d[1], d[0], 0.0])
        grasps += [gripper_quat(d, side), gripper_quat(d, -side), down_quat(yaw)]
    singular = 0
    for q in grasps:
        b = rotation_bins(q, 5)
        assert 18 + 4 <= b[1] <= 54 - 4                 # pitch well away from +-90 degrees
        err = (Rotation.from_quat(canonical_grasp(q)).inv() * Rotation.from_quat(rotation_from_bins(b, 5))).magnitude()
        assert np.degrees(err) < 4.4                     # within one 5-degree bin per axis
        singular += quaternion_to_discrete_euler(q, 5)[1] in (18, 54)
    assert singular >= 40    # PerAct's own frame is singular on every horizontal grasp


def test_mirror_grasps_share_one_rotation_target():
    """A half turn about the approach axis gives the same parallel-jaw grasp: both mirror handle
    grasps map to the same bins (x axis down); top-down grasps keep their own yaw."""
    from scipy.spatial.transform import Rotation

    from methods.voxact_b.data import rotation_bins, rotation_from_bins
    from tasks.base import down_quat, gripper_quat
    for yaw in np.linspace(-np.pi, np.pi, 13):
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        side = np.array([-d[1], d[0], 0.0])
        a, b = rotation_bins(gripper_quat(d, side), 5), rotation_bins(gripper_quat(d, -side), 5)
        assert np.array_equal(a, b)
        assert Rotation.from_quat(rotation_from_bins(a, 5)).as_matrix()[2, 0] < 0     # x axis down
        q1, q2 = down_quat(yaw), down_quat(yaw + np.pi)
        assert not np.array_equal(rotation_bins(q1, 5), rotation_bins(q2, 5))


@pytest.mark.integration
@pytest.mark.slow
def test_keyframe_replay_oracle_reaches_the_goal_with_snapped_targets(tmp_path):
    """The action space can express the demos: each demo's own keyframes, snapped to the centres
    of the 50^3 crop's voxels and to the 5-degree rotation bins (what a perfect policy predicts),
    replayed in the rollout's alternate schedule under the official budget, open the drawer and
    hold the cabinet."""
    from methods.voxact_b.oracle import replay_keyframes
    from tasks.demos import DemoSpec, record_demos
    path = record_demos(DemoSpec(task="open_drawer", split="train", num=2, cameras=("front",), image_size=32),
                        str(tmp_path), progress=False)
    res = replay_keyframes(path)
    assert [r["success"] for r in res] == [True, True], res
    assert {r["acting_arm"] for r in res} == {"left", "right"}
    # the replay issues the keyframes that move (pre-grasp, handle, close, pull), not the idle
    # arm's "stopped" ones every 5 frames, and fits the official 25 actions
    assert all(r["keyframes"][r["acting_arm"]] <= 6 and r["actions"] <= 25 for r in res)
    merged = replay_keyframes(path, merge_repeated_keyframes=True)   # what a policy trained on merged keyframes learns
    assert [r["success"] for r in merged] == [True, True]
    blind = replay_keyframes(path, time_order=False)    # the k-th keyframes paired, idle ones included
    assert all(b["keyframes"][b["acting_arm"]] > r["keyframes"][r["acting_arm"]] for b, r in zip(blind, res))


def test_merge_repeated_keyframes_drops_waits_but_keeps_the_final_hold():
    """A keyframe that repeats its predecessor's position and gripper state is a wait, dropped when
    the arm moves again later; the repeats at the end (holding a pose) stay."""
    from methods.voxact_b.data import merge_repeated_keyframes
    pos = np.zeros((10, 3))
    pos[3:] = [0.1, 0, 0]          # moves at frame 3
    pos[7:] = [0.2, 0, 0]          # and at frame 7
    pos[5] = [0.1, 0.003, 0]       # within the 5 mm tolerance
    grip = np.ones(10)
    grip[5:] = 0                   # closes at frame 5
    # keyframes: 1 (start pose), 2 (wait), 3 (move), 4 (wait), 5 (close), 6 (wait), 7 (move), 8, 9 (hold)
    assert merge_repeated_keyframes([1, 2, 3, 4, 5, 6, 7, 8, 9], pos, grip) == [1, 3, 5, 7, 8, 9]
    assert merge_repeated_keyframes([3, 4], pos, grip) == [3, 4]           # a trailing hold only
    assert merge_repeated_keyframes([], pos, grip) == []


@pytest.mark.integration
@pytest.mark.slow
def test_multi_task_policy_trains_on_three_tasks_and_acts_on_each(tmp_path):
    """Appendix "Multi-Task Experiment": one acting and one stabilizing policy trained on
    open_jar, open_drawer and put_item_in_drawer together (``harness train --task a,b,c``); the
    samples keep their task's goal and alpha crop, and the same checkpoints act on every task."""
    import json
    import os
    import subprocess
    import sys

    from harness.evaluation.evaluate import evaluate
    from methods.perception.voxel import PAPER_ALPHA
    tasks = ["open_jar", "open_drawer", "put_item_in_drawer"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-m", "harness", "train", "--task", ",".join(tasks), "--method", "voxact_b",
                        "--demos", "1", "--profile", "smoke", "--cameras", "front", "--image-size", str(SIZE),
                        "--option", "steps=2", "--option", "checkpoint_every=2", "--out", str(tmp_path), "--json"],
                       cwd=root, capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONPATH=root))
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["tasks"] == tasks and len(out["datasets"]) == 3
    cfg = VoxActBConfig.from_profile("smoke", image_size=SIZE, cameras=("front",))
    data = KeyframeDataset(out["datasets"], "acting", cfg)
    by_task = {s.task: s for s in data.samples}
    assert set(by_task) == set(tasks)
    assert len({s.goal for s in by_task.values()}) == 3
    for t, s in by_task.items():
        assert s.bounds.size == pytest.approx(PAPER_ALPHA[t] * 2.0)
    ck = {c["policy"]: c["path"] for c in out["checkpoints"]}
    runner = get_runner("voxact_b")({"image_size": SIZE, "cameras": ("front",), "episode_length": 1})
    runner.load(ck)
    for t in tasks:
        res = evaluate(runner, t, 1, image_size=SIZE, cameras=("front",), progress=False)
        assert res["episodes"] == 1 and runner.task == t


@pytest.mark.parametrize("method", ["voxact_b", "bimanual_peracts"])
def test_bench_train_runs_the_profiles_model(method):
    """``harness bench train``'s voxel-policy rows: a few real optimiser steps of the profile's
    model (here the smoke size, with the keyframe-index embedding)."""
    from methods.voxact_b.bench import bench_train
    r = bench_train(method, "smoke", iterations=2)
    assert r["iterations_per_s"] > 0 and r["predict_latency_ms"] > 0 and r["parameters"] > 0


@pytest.mark.integration
def test_auto_alpha_is_estimated_per_demo_and_never_falls_back(demos, tmp_path):
    """Appendix "Automatic Selection of alpha": with auto_alpha, training crops each demo at the
    alpha its own detected object gives (the demos' cabinets are scaled differently, so the alphas
    differ) and evaluation at the episode's; no detected points is an error, not the fixed alpha."""
    from harness.evaluation.evaluate import evaluate
    from methods.perception.voxel import PAPER_ALPHA
    from methods.voxact_b.data import crop_alpha
    cfg = _cfg(auto_alpha=True)
    data = KeyframeDataset([demos], "acting", cfg)
    assert len(data.alphas) == 2 and data.alphas[0] != data.alphas[1]
    assert all(0.1 < a < 0.5 and a != PAPER_ALPHA["open_drawer"] for a in data.alphas)
    with pytest.raises(ValueError, match="auto_alpha"):
        crop_alpha(cfg, "open_drawer", np.zeros((0, 3)))
    R = get_runner("voxact_b")
    ck = R({"image_size": SIZE, "auto_alpha": True, "steps": 2, "checkpoint_every": 2}).train([demos], str(tmp_path))
    from methods.checkpoint import read_header
    assert read_header(ck["acting"][-1].path)["training"]["alphas"] == [round(a, 4) for a in data.alphas]
    r = R({"image_size": SIZE, "auto_alpha": True})
    r.load({k: v[-1].path for k, v in ck.items()})
    evaluate(r, "open_drawer", 1, image_size=SIZE, progress=False)
    assert 0.1 < r.alpha < 0.5 and r.alpha != PAPER_ALPHA["open_drawer"]
