"""Keyframe training data for voxel policies, from the harness's HDF5 demos.

For one policy (``acting``, ``stabilizing``, ``left`` or ``right``) and each demo: the arm it
drives (the demo's acting arm, the other one, or a fixed arm), that arm's keyframes k_1..k_K (the
demo's stored ones, whose "stopped" buffer follows the arm's role; with ``keyframe_buffers`` the same
heuristic, ``tasks.keyframes``, rerun on the recorded gripper states and joint velocities with a
buffer by physical arm, as PerAct's single-arm policies extract them), and one sample per keyframe whose input is the observation at the previous keyframe (frame 0 for the
first) plus, as in PerAct's demo augmentation, every ``demo_augmentation_every``-th frame in
between, all with the next keyframe's gripper pose, open state and collide flag as target.

The crop centre of an episode is the object's ground-truth position at its first frame (the paper
trains on ground truth; evaluation uses the detector). With ``auto_alpha`` the crop's alpha is
estimated per demo, as the paper's appendix does: the detector runs on the demo's first front
image (the simulator stand-ins read the demo's recorded body ids), and alpha follows from the
detected object's extent (``methods.perception.voxel.auto_alpha``); a demo on which the detector
finds nothing is an error, not a fallback. PerAct's SE(3) augmentation (a random
translation and yaw about the crop centre) moves the point cloud and the target pose together.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass

import h5py
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from methods.perception import SceneBounds, bounds_for, fuse_cameras, quaternion_to_discrete_euler, voxelize
from methods.perception.voxel import PAPER_ALPHA, SCENE_SIZE_X, point_to_voxel_index
from tasks.demos import DemoContentError, absent_fields, check_schema
from tasks.keyframes import keyframes
from tasks.types import CameraObs

ARM_INDEX = {"left": 0, "right": 1}

# The rotation value map bins the Euler angles (xyz, 5 degrees) of the gripper frame turned by
# 90 degrees about its own z axis. PerAct bins the gripper frame itself; its Euler angles are
# singular (gimbal lock, pitch = +-90 degrees) whenever the gripper's x axis is vertical, which is
# the case for every horizontal grasp here (the drawer handles, the jar's side grasp, the
# hand-over), where the bins of roll and yaw stop being unique and the targets are not learnable.
# Turned by 90 degrees the singular poses are those with a vertical closing (y) axis, which no
# expert uses. Measured: with PerAct's frame the acting policy's open_drawer pre-grasp came out
# 122 degrees from the expert's after 6000 steps.
ROTATION_FRAME = Rotation.from_euler("z", 90, degrees=True)


# A parallel-jaw gripper is symmetric under a half turn about its approach (z) axis. For the
# horizontal grasps (drawer handles, the jar's side, the hand-over) the experts keep whichever of
# the two mirror grasps the arm reaches from home, so the same layout family gives targets 180
# degrees apart (measured on 10 open_drawer demos: the left arm's handle grasp was x-up in 2, x-down
# in 3; val layouts x-up in all 3). The targets are mapped to one representative of the pair, the
# one with the gripper's x axis pointing down; top-down grasps (z within 60 degrees of vertical)
# are left as they are.
HALF_TURN_Z = Rotation.from_euler("z", 180, degrees=True)


def canonical_grasp(quat) -> np.ndarray:
    r = Rotation.from_quat(quat)
    m = r.as_matrix()
    if abs(m[2, 2]) < 0.5 and m[2, 0] > 0:
        return (r * HALF_TURN_Z).as_quat()
    return np.asarray(quat, dtype=np.float64)


def rotation_bins(quat, resolution: int) -> np.ndarray:
    return quaternion_to_discrete_euler((Rotation.from_quat(canonical_grasp(quat)) * ROTATION_FRAME).as_quat(),
                                        resolution)


def rotation_from_bins(bins, resolution: int) -> np.ndarray:
    from methods.perception import discrete_euler_to_quaternion
    q = discrete_euler_to_quaternion(bins, resolution)
    return (Rotation.from_quat(q) * ROTATION_FRAME.inv()).as_quat()


def merge_repeated_keyframes(keyframes, poses, gripper_open, tol: float = 0.005, rot_tol: float = 0.09) -> list[int]:
    """Drops each keyframe that repeats its predecessor (same position within ``tol`` metres, the
    same rotation within ``rot_tol`` radians when ``poses`` carry quaternions (N, 7), the same
    gripper state) and is followed by a keyframe that moves: a "stopped" keyframe where the arm
    only waits. Such a keyframe's inputs look like the next segment's (the arm at the same pose)
    while its target is to stay, so the next-best voxel is ambiguous (measured on open_drawer: 3 of
    the acting arm's 9 keyframes per demo). Trailing repeats, the arm holding its pose until the
    end (the stabilizing arm pressing the cabinet top), are kept: they are its only "hold" data."""
    kfs = [int(k) for k in keyframes]
    poses = np.asarray(poses, float)

    def same(a: int, b: int) -> bool:
        turned = poses.shape[1] >= 7 and 2 * np.arccos(min(1.0, abs(float(poses[a, 3:7] @ poses[b, 3:7])))) > rot_tol
        return (np.linalg.norm(poses[a, :3] - poses[b, :3]) <= tol and not turned
                and (gripper_open[a] >= 0.5) == (gripper_open[b] >= 0.5))
    last_move = max((j for j in range(len(kfs)) if j == 0 or not same(kfs[j], kfs[j - 1])), default=0)
    return [k for j, k in enumerate(kfs) if j == 0 or j > last_move or not same(k, kfs[j - 1])]


def policy_arm(policy: str, acting_arm: str) -> str:
    if policy in ("left", "right"):
        return policy
    if policy == "acting":
        return acting_arm
    if policy == "stabilizing":
        return "right" if acting_arm == "left" else "left"
    raise ValueError(f"unknown policy {policy!r}")


def proprio_vector(gripper_open: dict, fingers: dict, keyframe_index: int, episode_length: int,
                   arm: str | None = None) -> np.ndarray:
    """Both grippers' open state, the four finger positions (x25: metres -> ~[0, 1]) and PerAct's
    timestep feature in [-1, 1]; with ``arm`` (``proprio: own_arm``, PerAct's single-arm policy)
    that arm's open state, its two finger positions and the timestep."""
    t = (1.0 - keyframe_index / max(1, episode_length - 1)) * 2.0 - 1.0
    if arm is not None:
        return np.array([gripper_open[arm], *(np.asarray(fingers[arm]) * 25), t], dtype=np.float32)
    return np.array([gripper_open["left"], gripper_open["right"], *(np.asarray(fingers["left"]) * 25),
                     *(np.asarray(fingers["right"]) * 25), t], dtype=np.float32)


def proprio_size(cfg) -> int:
    """The number of proprioception inputs of ``cfg``'s policies (``proprio``)."""
    return 4 if cfg.proprio == "own_arm" else 7


def crop_alpha(cfg, task: str, object_points: np.ndarray | None = None) -> float:
    """The crop's alpha: estimated from the detected object's points with ``auto_alpha`` (which
    then needs them: none is an error), else the configured or the paper's per-task value."""
    from methods.perception.voxel import auto_alpha
    if cfg.auto_alpha:
        if object_points is None or not len(object_points):
            raise ValueError(f"auto_alpha: no detected object points to estimate alpha from ({task})")
        return auto_alpha(object_points)
    return cfg.alpha if cfg.alpha is not None else PAPER_ALPHA[task]


def crop_bounds(cfg, task: str, centre: np.ndarray, object_points: np.ndarray | None = None) -> SceneBounds:
    if not cfg.crop:
        return bounds_for(1.0)
    return bounds_for(crop_alpha(cfg, task, object_points), centre)


def detected_points(obs, task: str, detector) -> np.ndarray:
    """World points of the front camera under the detector's mask (the object of interest)."""
    from methods.perception.detection import TASK_QUERY, front_points
    det = detector.detect(obs, TASK_QUERY[task])
    pts, valid = front_points(obs.cameras["front"])
    return pts[det.mask & valid]


def demo_object_points(ep: h5py.Group, task: str, cfg) -> np.ndarray:
    """The detector's object points on a demo's first front image (auto-alpha in training)."""
    from methods.perception import make_detector
    from tasks.types import Observation, Privileged, StandIn
    if "front" not in ep["cameras"]:
        raise ValueError(f"auto_alpha: demo {ep.name} has no front camera to detect the object in")
    obs = Observation(cameras=_cameras_at(ep, ["front"], 0), arms={}, timestep=0)
    recorded = Privileged(object_position=ep["object_position"][0], acting_arm=str(ep.attrs["acting_arm"]),
                          object_ids={k: int(v) for k, v in ep["object_ids"].attrs.items()}, goal=str(ep.attrs["goal"]))
    det = make_detector(cfg.detector, stand_in=StandIn(lambda: recorded), **cfg.detector_config)
    pts = detected_points(obs, task, det)
    if not len(pts):
        raise ValueError(f"auto_alpha: the {cfg.detector} detector found no object in demo {ep.name}")
    return pts


@dataclass
class Sample:
    points: np.ndarray       # (N, 3) float32, world
    colours: np.ndarray      # (N, 3) uint8
    proprio: np.ndarray      # (7,)
    step: int                # the keyframe index j of the target (the rollout's prediction count)
    goal: str
    arm_id: int
    target_pose: np.ndarray  # (7,) xyz + quat xyzw
    target_open: int
    target_collide: int
    bounds: SceneBounds
    task: str


def _cameras_at(ep: h5py.Group, names, t: int) -> dict[str, CameraObs]:
    out = {}
    for c in names:
        g = ep[f"cameras/{c}"]
        out[c] = CameraObs(rgb=g["rgb"][t], depth=g["depth"][t], seg=g["seg"][t].astype(np.int32),
                           intrinsics=g["intrinsics"][()], extrinsics=g["extrinsics"][t])
    return out


def _keep_near(points: np.ndarray, colours: np.ndarray, bounds: SceneBounds, margin: float):
    c = bounds.centre
    half = bounds.size / 2 * 1.42 + margin
    m = np.all(np.abs(points - c) <= half, axis=1)
    return points[m], colours[m]


def arm_keyframes(ep: h5py.Group, arm: str, cfg) -> list[int]:
    """The keyframes one policy of ``cfg`` learns for ``arm`` in demo episode ``ep`` (module doc):
    the stored ones, or with ``keyframe_buffers`` the heuristic rerun with that arm's buffer; then,
    with ``merge_repeated_keyframes``, without the repeated "stopped" ones."""
    opened = ep[f"arms/{arm}/gripper_open"][()]
    if cfg.keyframe_buffers is None:
        kfs = [int(k) for k in ep[f"keyframes/{arm}"][()]]
    else:
        kfs = keyframes(opened, ep[f"arms/{arm}/joint_velocities"][()], cfg.keyframe_buffers[arm])
    if cfg.merge_repeated_keyframes:
        kfs = merge_repeated_keyframes(kfs, ep[f"arms/{arm}/gripper_pose"][()], opened)
    return kfs


class KeyframeDataset:
    def __init__(self, paths: list[str], policy: str, cfg, progress: bool = False):
        self.cfg = cfg
        self.samples: list[Sample] = []
        self.alphas: list[float] = []      # per demo: the crop's alpha (its cube's side / 2 m)
        from tqdm import tqdm
        for path in paths:
            with h5py.File(path, "r") as f:
                check_schema(f, path)
                if absent_fields(f):
                    raise DemoContentError(f"{path}: holds no {', '.join(absent_fields(f))} (demos imported from a "
                                           f"{f.attrs.get('source', 'other')} dataset); the voxel policies read "
                                           f"depth, segmentation and the object's position: record demos with "
                                           f"harness demos")
                task = f.attrs["task"]
                cams = [c for c in cfg.cameras if c in json.loads(f.attrs["cameras"])]
                if not cams:
                    raise ValueError(f"{path}: none of the cameras {cfg.cameras} were recorded")
                names = sorted(k for k in f if k.startswith("episode_"))
                for name in tqdm(names, desc=f"keyframes {policy} {os.path.basename(path)}", unit="demo",
                                 disable=not progress, file=sys.stderr, leave=False):
                    self._add_episode(f[name], task, cams, policy)
        if not self.samples:
            raise ValueError("no keyframe samples in the datasets")

    def _add_episode(self, ep: h5py.Group, task: str, cams, policy: str) -> None:
        cfg = self.cfg
        acting = ep.attrs["acting_arm"]
        arm = policy_arm(policy, acting)
        goal = ep.attrs["goal"]
        arms = {a: {k: ep[f"arms/{a}/{k}"][()] for k in ("gripper_open", "finger_positions", "gripper_pose")}
                for a in ("left", "right")}
        kfs = arm_keyframes(ep, arm, cfg)
        collide = ep[f"actions/{arm}/collide"][()]
        centre = ep["object_position"][0]
        bounds = crop_bounds(cfg, task, centre, demo_object_points(ep, task, cfg) if cfg.auto_alpha and cfg.crop else None)
        self.alphas.append(float(bounds.size[0] / SCENE_SIZE_X) if cfg.crop else 1.0)
        cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        prev = 0
        for j, k in enumerate(kfs):
            frames = [prev] + list(range(prev + cfg.demo_augmentation_every, k, cfg.demo_augmentation_every))
            for t in frames:
                if t not in cache:
                    cloud = fuse_cameras(_cameras_at(ep, cams, t))
                    pts = cloud.points.numpy().astype(np.float32)
                    col = (cloud.colours.numpy() * 255).round().astype(np.uint8)
                    cache[t] = _keep_near(pts, col, bounds, cfg.aug_translation + 0.05)
                pts, col = cache[t]
                prop = proprio_vector({a: arms[a]["gripper_open"][t] for a in arms},
                                      {a: arms[a]["finger_positions"][t] for a in arms}, j, cfg.episode_length,
                                      arm if cfg.proprio == "own_arm" else None)
                self.samples.append(Sample(points=pts, colours=col, proprio=prop, step=j, goal=goal, arm_id=ARM_INDEX[arm],
                                           target_pose=arms[arm]["gripper_pose"][k].astype(np.float64),
                                           target_open=int(arms[arm]["gripper_open"][k] >= 0.5),
                                           target_collide=int(bool(collide[k])), bounds=bounds, task=task))
            prev = k

    def __len__(self) -> int:
        return len(self.samples)

    # ------------------------------------------------------------------ batches
    def augment(self, s: Sample, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """PerAct's SE(3) augmentation about the crop centre; retried until the target stays in
        the grid (else the sample is used as recorded)."""
        cfg = self.cfg
        if cfg.aug_translation <= 0 and cfg.aug_yaw_deg <= 0:
            return s.points, s.target_pose
        c = s.bounds.centre
        margin = s.bounds.size / cfg.voxel_size
        for _ in range(10):
            t = rng.uniform(-cfg.aug_translation, cfg.aug_translation, 3)
            yaw = np.deg2rad(rng.uniform(-cfg.aug_yaw_deg, cfg.aug_yaw_deg))
            R = Rotation.from_euler("z", yaw)
            p = R.apply(s.target_pose[:3] - c) + c + t
            if np.all(p > s.bounds.lo + margin) and np.all(p < s.bounds.hi - margin):
                pts = (R.apply(s.points - c) + c + t).astype(np.float32)
                q = (R * Rotation.from_quat(s.target_pose[3:])).as_quat()
                return pts, np.concatenate([p, q])
        return s.points, s.target_pose

    def batch(self, idx, rng: np.random.Generator | None, device: str = "cpu") -> dict:
        cfg = self.cfg
        pts, cols, bounds, poses = [], [], [], []
        for i in idx:
            s = self.samples[i]
            p, pose = self.augment(s, rng) if rng is not None else (s.points, s.target_pose)
            pts.append(torch.from_numpy(p))
            cols.append(torch.from_numpy(s.colours))
            bounds.append(s.bounds)
            poses.append(pose)
        vox = voxelize(pts, cols, bounds, cfg.voxel_size).to(device)
        V = cfg.voxel_size
        trans, rot = [], []
        for pose, b in zip(poses, bounds):
            ijk = point_to_voxel_index(pose[:3], b, V)
            trans.append(int(ijk[0]) * V * V + int(ijk[1]) * V + int(ijk[2]))
            rot.append(rotation_bins(pose[3:], cfg.rotation_resolution))
        ss = [self.samples[i] for i in idx]
        return {
            "voxels": vox,
            "proprio": torch.from_numpy(np.stack([s.proprio for s in ss])).to(device),
            "goals": [s.goal for s in ss],
            "arm_id": torch.tensor([s.arm_id for s in ss], device=device),
            "step": torch.tensor([s.step for s in ss], device=device),
            "target": {"trans": torch.tensor(trans, device=device),
                       "rot": torch.from_numpy(np.stack(rot).astype(np.int64)).to(device),
                       "open": torch.tensor([s.target_open for s in ss], device=device),
                       "collide": torch.tensor([s.target_collide for s in ss], device=device),
                       "arm_id": torch.tensor([s.arm_id for s in ss], device=device)},
            "poses": np.stack(poses), "bounds": bounds,
        }
