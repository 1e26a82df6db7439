"""Demonstrations: run the scripted expert, record every control step, write one HDF5 file.

Layout (``SCHEMA_VERSION`` 3; 2: joint velocities are control-step averages; 3: the official task
definitions, sequential arms, starting-state noise)::

    /                       attrs: schema_version, task, split, num, seed, variations (json),
                                   cameras, control_hz, image_size, retries, episodes
    /episode_000            attrs: seed, acting_arm, goal, variation (json: its colour too), steps
        cameras/<name>/rgb           (T, H, W, 3) uint8
        cameras/<name>/depth         (T, H, W) float32, metres
        cameras/<name>/seg           (T, H, W) int16, body id (-1 background)
        cameras/<name>/intrinsics    (3, 3) float64
        cameras/<name>/extrinsics    (T, 4, 4) float64, camera-to-world
        arms/<arm>/joint_positions   (T, 7)    arms/<arm>/joint_velocities (T, 7)
        arms/<arm>/gripper_open      (T,)      arms/<arm>/gripper_pose     (T, 7) xyz + quat xyzw
        arms/<arm>/finger_positions  (T, 2)
        actions/<arm>/joint_positions (T, 7)   the joint targets commanded after frame t
        actions/<arm>/gripper_open    (T,)
        actions/<arm>/collide         (T,) bool, the collide flag of the keyframe motion under way
        object_position              (T, 3)  the object of interest, world frame
        keyframes/<arm>              (K,) int64, frame indices (tasks.keyframes)
        object_ids                   attrs: name -> body id

Frame t is the observation before action t. Episodes the expert fails are not stored; the number
of retries (fresh seeds drawn for a failed episode) is. The same arguments write identical arrays.

As officially (``RB/backend/task_two_robots.py``): the arms run their waypoints one after the
other (all the stabilizing arm's, then the acting arm's: the task's ``expert``), and before the
first recorded frame each arm makes an unrecorded move from HOME to HOME plus the task's
starting-state offset (``Task.start_noise``, drawn from the episode's seed). Keyframes use the
official stopped buffers (acting 4, stabilizing 12; Hand Over Item 15 for both). Readers call
``check_schema`` and refuse files of another schema with one line.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import dataclass

import h5py
import numpy as np

from tasks.base import episode_arm, episode_seed
from tasks.env import BimanualEnv, run_expert
from tasks.keyframes import ACTING_BUFFER, STABILIZING_BUFFER, keyframes
from tasks.scene import CAMERA_NAMES, CONTROL_HZ
from tasks.types import ARMS, Observation

SCHEMA_VERSION = 4          # 4: the simulator backend in the attributes and the key
MAX_RETRIES_PER_EPISODE = 10
HAND_OVER_BUFFER = 15      # official: hand_over_item uses 15 for both arms


class SchemaError(ValueError):
    """A demo file written by another schema version."""


class DemoContentError(ValueError):
    """A demo file that lacks what its reader needs (e.g. one imported from a LeRobot dataset,
    which holds no depth, segmentation or object position); the message is one line."""


def absent_fields(f: h5py.File) -> list[str]:
    """The layout's fields a file does not hold (its ``absent`` attribute: demo files imported
    from a LeRobot dataset, ``harness.lerobot``); [] for recorded demos."""
    return list(json.loads(f.attrs.get("absent", "[]")))


def check_schema(f: h5py.File, path: str = "") -> None:
    """Raises SchemaError (one line naming the file and both versions) unless ``f`` is of
    SCHEMA_VERSION."""
    got = int(f.attrs.get("schema_version", -1))
    if got != SCHEMA_VERSION:
        raise SchemaError(f"{path or f.filename}: demo schema {got}, this code reads schema {SCHEMA_VERSION}; "
                          f"record the demos again")


@dataclass
class DemoSpec:
    task: str
    split: str = "train"
    num: int = 10
    seed: int | None = None       # base of the split's seed stream (defaults: train 0, val 43, test 88)
    fas: bool = False
    nsv: bool = False
    appearance: str | None = None
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: int = 128
    spawn: str = "official"
    sim: str = "pybullet"          # the simulator backend that records them
    colours: str = "official"      # tasks.colours: RLBench's 20 per episode, or "fixed"

    def key(self) -> str:
        from tasks.registry import get_task
        d = dict(task=self.task, split=self.split, num=self.num, seed=self.seed, fas=self.fas, nsv=self.nsv,
                 appearance=self.appearance, cameras=list(self.cameras), image_size=self.image_size,
                 schema=SCHEMA_VERSION, task_version=get_task(self.task).version, spawn=self.spawn, sim=self.sim)
        if self.colours != "official":      # keys made before the switch stay
            d["colours"] = self.colours
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:10]

    def filename(self) -> str:
        return f"{self.task}_{self.split}_n{self.num}_{self.key()}.h5"


class Recorder:
    """One episode's frames (every camera rendered), the object's position and the commanded
    actions, control step by control step: ``first()`` at the start, the instance as the
    executor's ``on_step`` (or an env's ``watch`` hook) after each step, ``finish()`` at the end;
    ``write_episode`` stores it. Used for demos, and by ``harness eval --export-lerobot``."""

    def __init__(self, env: BimanualEnv):
        self.env = env
        self.frames: list[Observation] = []
        self.object_positions: list[np.ndarray] = []    # privileged: the demos' ground truth
        self.actions: list[dict] = []

    def _frame(self) -> None:
        self.frames.append(self.env.observe().rendered())
        self.object_positions.append(self.env.privileged().object_position)

    def first(self) -> None:
        self._frame()

    def __call__(self, scene, targets=None) -> None:
        self.actions.append({a: self._action(scene, a) for a in ARMS})
        self._frame()

    @staticmethod
    def _action(scene, a):
        arm = scene.arms[a]
        return arm.target_q.copy(), float(arm.gripper_cmd), bool(arm.motion_collide)

    def finish(self) -> None:
        s = self.env.scene
        self.actions.append({a: self._action(s, a) for a in ARMS})


def write_episode(grp: h5py.Group, rec: Recorder, env: BimanualEnv, seed: int) -> None:
    """Writes ``rec``'s episode into ``grp`` in the layout of the module doc."""
    comp = dict(compression="gzip", compression_opts=1, shuffle=True)
    t = env.task
    frames = rec.frames
    grp.attrs.update(seed=seed, acting_arm=t.acting_arm, goal=t.goal, variation=json.dumps(t.v.to_dict()),
                     steps=len(frames))
    for c in env.cameras:
        cg = grp.create_group(f"cameras/{c}")
        cg.create_dataset("rgb", data=np.stack([f.cameras[c].rgb for f in frames]), chunks=(1, *frames[0].cameras[c].rgb.shape), **comp)
        cg.create_dataset("depth", data=np.stack([f.cameras[c].depth for f in frames]), chunks=(1, *frames[0].cameras[c].depth.shape), **comp)
        cg.create_dataset("seg", data=np.stack([f.cameras[c].seg for f in frames]).astype(np.int16), chunks=(1, *frames[0].cameras[c].seg.shape), **comp)
        cg.create_dataset("intrinsics", data=frames[0].cameras[c].intrinsics)
        cg.create_dataset("extrinsics", data=np.stack([f.cameras[c].extrinsics for f in frames]))
    for a in ARMS:
        ag = grp.create_group(f"arms/{a}")
        for field in ("joint_positions", "joint_velocities", "gripper_pose", "finger_positions"):
            ag.create_dataset(field, data=np.stack([getattr(f.arms[a], field) for f in frames]).astype(np.float64))
        ag.create_dataset("gripper_open", data=np.array([f.arms[a].gripper_open for f in frames], dtype=np.float64))
        act = grp.create_group(f"actions/{a}")
        act.create_dataset("joint_positions", data=np.stack([x[a][0] for x in rec.actions]))
        act.create_dataset("gripper_open", data=np.array([x[a][1] for x in rec.actions], dtype=np.float64))
        act.create_dataset("collide", data=np.array([x[a][2] for x in rec.actions], dtype=bool))
        buf = (HAND_OVER_BUFFER if t.name == "hand_over_item" else
               ACTING_BUFFER if a == t.acting_arm else STABILIZING_BUFFER)
        kf = keyframes(ag["gripper_open"][()], ag["joint_velocities"][()], buf)
        grp.create_dataset(f"keyframes/{a}", data=np.asarray(kf, dtype=np.int64))
    grp.create_dataset("object_position", data=np.stack(rec.object_positions))
    og = grp.create_group("object_ids")
    og.attrs.update({k: int(v) for k, v in env.privileged().object_ids.items()})


def arrays_sha256(path: str) -> str:
    """The SHA-256 of a demo file's arrays: every dataset's name, dtype, shape and bytes, in name
    order. Two recordings of the same demos have the same digest whatever HDF5 wrote around them."""
    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        names: list[str] = []
        f.visit(lambda n: names.append(n) if isinstance(f[n], h5py.Dataset) else None)
        for n in sorted(names):
            a = np.ascontiguousarray(f[n][()])
            h.update(f"{n}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
    return h.hexdigest()


def record_demos(spec: DemoSpec, out_dir: str, progress: bool = True) -> str:
    """Writes ``out_dir/spec.filename()`` (atomically: a temporary name, then a rename) and
    returns its path. An existing complete file is reused."""
    if spec.num <= 0:
        raise ValueError(f"num must be positive, got {spec.num}")
    os.makedirs(out_dir, exist_ok=True)
    final = os.path.join(out_dir, spec.filename())
    if os.path.exists(final):
        return final
    from tqdm import tqdm

    from tasks.atomic import atomic_path
    retries = 0
    with atomic_path(final, suffix=".h5") as tmp:
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs.update(schema_version=SCHEMA_VERSION, task=spec.task, split=spec.split, num=spec.num,
                           seed=-1 if spec.seed is None else spec.seed,
                           variations=json.dumps(dict(fas=spec.fas, nsv=spec.nsv, appearance=spec.appearance, spawn=spec.spawn,
                                                      colours=spec.colours)),
                           sim=spec.sim,
                           cameras=json.dumps(list(spec.cameras)), control_hz=CONTROL_HZ, image_size=spec.image_size)
            bar = tqdm(range(spec.num), desc=f"demos {spec.task}/{spec.split}", unit="demo", disable=not progress,
                       file=sys.stderr)
            for i in bar:
                arm = episode_arm(i, spec.num, spec.fas)
                base = episode_seed(spec.split, i, spec.seed)
                for attempt in range(MAX_RETRIES_PER_EPISODE + 1):
                    seed = base + attempt * 1_000_000_007 % (2**31)
                    env = BimanualEnv(spec.task, seed=seed, acting_arm=arm, fas=spec.fas, nsv=spec.nsv,
                                      appearance=spec.appearance, spawn=spec.spawn, colours=spec.colours,
                                      cameras=spec.cameras,
                                      image_size=spec.image_size, sim=spec.sim)
                    env.reset()
                    try:
                        env.move_to_start(env.task.start_noise(np.random.default_rng([seed, 7])))
                    except RuntimeError:
                        env.close()
                        retries += 1
                        continue
                    rec = Recorder(env)
                    rec.first()
                    ok = run_expert(env, on_step=rec) == "success"
                    if ok:
                        rec.finish()
                        write_episode(f.create_group(f"episode_{i:03d}"), rec, env, seed)
                        env.close()
                        break
                    env.close()
                    retries += 1
                else:
                    raise RuntimeError(f"the expert failed episode {i} of {spec.task} {MAX_RETRIES_PER_EPISODE + 1} times")
                bar.set_postfix(retries=retries)
            f.attrs["retries"] = retries
            f.attrs["episodes"] = spec.num
    return final


def load_episode(path: str, index: int) -> dict:
    """One episode as nested dicts of numpy arrays (and its attrs under "attrs")."""
    def read(g):
        out = {}
        for k, v in g.items():
            out[k] = read(v) if isinstance(v, h5py.Group) else v[()]
        if g.attrs:
            out["attrs"] = dict(g.attrs)
        return out
    with h5py.File(path, "r") as f:
        check_schema(f, path)
        return read(f[f"episode_{index:03d}"])
