"""Seeing what a policy did: evaluation episodes as MP4, at a steady frame rate through each motion.

``RecordingEnv(env, runner, every=N)`` wraps a ``tasks.env.BimanualEnv`` for one or more
evaluation episodes (runners need no change). Through the env's observer hook
(``BimanualEnv.watch``: the scene calls it after every N-th control step, whatever moves the arms:
a keyframe motion, its gripper steps, a joint action, a runner stepping the scene itself) it
renders the video's cameras every N control steps, plus the reset's frame and the final state's;
and it keeps each arm's current keyframe target (the ``PoseAction`` positions of the motion in
progress: what the runner returned, or what a runner driving the executor itself, the scripted
expert, sent it). A frame shows the target of the motion it is part of; the frame a keyframe
action is taken from shows that action's. ``finish`` closes an episode into an ``EpisodeFrames``;
``stop`` removes the hook. The video plays in simulated time: ``CONTROL_HZ / N`` frames a second.

What recording costs stays with the K episodes recorded: ``harness.evaluation.evaluate`` wraps the env only
for them. When K covers every episode run, each is recorded as it runs; otherwise the evaluation
runs unrecorded (nothing renders for the video, no hook is installed), picks its K episodes
(failures first, then the earliest: ``select_videos``) and runs each of them again, recorded,
with the same seed and arm; the replay's outcome, control steps, keyframes and waypoint misses
are compared with the evaluation's (``replay_matches`` in the entry; a runner that is not
deterministic for a given episode seed shows as False, and its video is of the replay).

``write_episode(ep, out_dir, ...)`` writes, each atomically (temporary name, then renamed):

- ``<stem>.mp4``: per frame the front camera, each arm's current keyframe target projected into
  it (left blue, right orange), the outcome in the corner (success, or the failure cause), and the
  wrist cameras beside it; H.264 (yuv420p) through ``imageio``'s ffmpeg (the ``imageio-ffmpeg``
  wheel's binary), at ``CONTROL_HZ / every`` frames a second;
- ``<stem>_first.png`` and ``<stem>_last.png``: the first and last composed frames;
- ``<stem>_voxels/k<NN>_<arm>.png``: for voxel-grid keyframe methods (a runner with a crop
  ``voxel_bounds`` and ``voxel_grid``), the cropped grid of each prediction, recomputed from the
  observation the prediction was made from with the runner's own perception functions and drawn as
  three orthographic views (``voxel_views``: top, front, side; ``harness show`` draws the same grid
  in 3-D, seconds a grid), plus ``k<NN>_<arm>.npz`` (the grid's
  occupancy, RGB as uint8 and the crop's ``lo``/``hi`` corners);
- ``<stem>.json``: what the page builder (``reports/html.py``) reads: the episode's index, seed,
  arm, outcome, frame count, fps, control steps a frame (``every``), whether it was replayed
  (``replay_matches`` then) and the file names above (relative to the folder).
"""
from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field

import numpy as np

from tasks.atomic import atomic_path, atomic_write
from tasks.scene import CONTROL_HZ

#: the video's panels, left to right (those the evaluation's cameras have)
PANELS = ("front", "left_wrist", "right_wrist")
ARM_COLOURS = {"left": (40, 120, 255), "right": (255, 140, 0)}
#: control steps per video frame by default: 10 frames a second of simulated time at 20 Hz control
VIDEO_EVERY = 2
MIN_PANEL = 192           # panels are scaled up (nearest) to at least this many pixels


@dataclass
class Prediction:
    frame: int                     # the frame the prediction was made from
    arms: tuple[str, ...]
    obs: object                    # that frame's Observation (its cameras: the grid is recomputed)
    bounds: object


@dataclass
class EpisodeFrames:
    index: int
    seed: int
    acting_arm: str
    success: bool
    failure: str
    frames: list[dict[str, np.ndarray]]             # per frame: panel -> (H, W, 3) uint8
    cams: list[tuple[np.ndarray, np.ndarray]]       # per frame: the front camera's (K, camera-to-world)
    targets: list[dict[str, np.ndarray]]            # per frame: arm -> target position (world)
    predictions: list[Prediction] = field(default_factory=list)
    every: int = VIDEO_EVERY                        # control steps between frames
    timesteps: list[int] = field(default_factory=list)   # per frame: the control step it shows
    replay: dict | None = None                      # a replayed episode: {"matches": bool, ...}

    @property
    def fps(self) -> float:
        """Frames a second that play the episode in simulated time."""
        return CONTROL_HZ / self.every


class _RecordingExecutor:
    """The executor of a runner that drives it itself: the targets of each keyframe motion."""

    def __init__(self, rec: "RecordingEnv", executor):
        object.__setattr__(self, "_rec", rec)
        object.__setattr__(self, "_ex", executor)

    def __getattr__(self, name):
        return getattr(self._ex, name)

    def __setattr__(self, name, value):
        setattr(self._ex, name, value)

    def execute_keyframe(self, actions, *a, **kw):
        self._rec._mark(actions)
        try:
            return self._ex.execute_keyframe(actions, *a, **kw)
        finally:
            self._rec._motion_done()


class EnvProxy:
    """An env as a runner sees it, with a recorder's own state beside it: every attribute whose
    name does not start with ``_`` is the env's, read and written (run_expert sets env.failure)."""

    def __init__(self, env):
        object.__setattr__(self, "_env", env)

    def __getattr__(self, name):
        return getattr(self._env, name)

    def __setattr__(self, name, value):
        if name.startswith("_"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._env, name, value)


class RecordingEnv(EnvProxy):
    """A ``BimanualEnv`` that records its episodes' frames (module doc; everything else is the env's)."""

    def __init__(self, env, runner=None, every: int = VIDEO_EVERY):
        super().__init__(env)
        self._runner = runner
        self._every = int(every)
        self._panels = tuple(c for c in PANELS if c in env.cameras) or tuple(env.cameras[:1])
        self._begin()
        env.watch(self._on_control_step, self._every)

    @property
    def executor(self):
        ex = self._env.executor
        return None if ex is None else _RecordingExecutor(self, ex)

    def stop(self) -> None:
        """Removes the env's observer hook: the env records nothing more."""
        self._env.watch(None)

    def _begin(self) -> None:
        self._frames, self._cams, self._targets, self._steps, self._preds = [], [], [], [], []
        self._current: dict[str, np.ndarray] = {}      # the motion in progress: arm -> target
        self._from = -1                                # the control step the motion started from
        self._policy_obs = None                        # the latest observation the runner was given

    def _on_control_step(self, scene) -> None:
        self._capture(scene.observe(self._panels), scene.timestep)

    def _capture(self, obs, timestep: int) -> None:
        self._frames.append({c: obs.cameras[c].rgb for c in self._panels})
        cam = obs.cameras[self._panels[0]]
        self._cams.append((np.asarray(cam.intrinsics, float), np.asarray(cam.extrinsics, float)))
        self._targets.append(dict(self._current))
        self._steps.append(int(timestep))

    def _now(self) -> bool:
        """Whether the latest frame shows the scene as it is now."""
        return bool(self._steps) and self._steps[-1] == self._env.scene.timestep

    def _mark(self, action) -> None:
        """The keyframe targets of ``action``, about to be executed from the current state."""
        from tasks.types import PoseAction
        pose = {a: x for a, x in (action or {}).items() if isinstance(x, PoseAction)}
        if not pose:
            return
        self._current = {a: np.asarray(x.position, float) for a, x in pose.items()}
        self._from = self._env.scene.timestep
        if self._now():
            self._targets[-1] = dict(self._current)     # the frame the action is taken from
        bounds = self._runner.voxel_bounds() if self._runner is not None else None
        obs = self._policy_obs
        if bounds is not None and obs is not None and obs.timestep == self._env.scene.timestep:
            # the prediction's observation, every camera rendered now (its crop grid is recomputed later)
            self._preds.append(Prediction(max(len(self._frames) - 1, 0), tuple(sorted(pose)), obs.rendered(), bounds))

    def _motion_done(self) -> None:
        """A step ended: the frame of the state it reached is the one the next action is taken from
        (a motion that failed before moving leaves its target on the frame it was taken from)."""
        self._current = {}
        if self._now() and self._steps[-1] > self._from:
            self._targets[-1] = {}

    def reset(self, *, seed=None, options=None):
        obs, info = self._env.reset(seed=seed, options=options)
        self._begin()
        self._policy_obs = obs
        self._capture(obs, obs.timestep)          # the policy's own (lazy) cameras: rendered once
        return obs, info

    def replace_after_roles(self):
        """The evaluation's re-placement (``tasks.env``): the episode, and so its video, starts again
        from the observation after it (the control steps count from there)."""
        obs, info = self._env.replace_after_roles()
        self._begin()
        self._policy_obs = obs
        self._capture(obs, obs.timestep)
        return obs, info

    def step(self, action):
        self._mark(action)
        try:
            out = self._env.step(action)
        finally:
            self._motion_done()
        self._policy_obs = out[0]
        return out

    def finish(self, index: int, result) -> EpisodeFrames:
        """The episode just run (``result``: its ``EpisodeResult``), with the final state's frame
        when the last one is older."""
        scene = self._env.scene
        if scene is not None and not self._now():
            self._capture(scene.observe(self._panels), scene.timestep)
        ep = EpisodeFrames(index=index, seed=int(result.seed), acting_arm=str(result.acting_arm),
                           success=bool(result.success), failure=str(result.failure), frames=self._frames,
                           cams=self._cams, targets=self._targets, predictions=self._preds, every=self._every,
                           timesteps=self._steps)
        self._begin()
        return ep


def select_videos(entries: list[dict], k: int) -> tuple[list[dict], list[dict]]:
    """(kept, dropped) of written videos' entries: ``k`` of them, failures first, then the earliest."""
    order = sorted(entries, key=lambda e: (bool(e["success"]), int(e["episode"])))
    kept = sorted(order[:k], key=lambda e: int(e["episode"]))
    return kept, order[k:]


# ------------------------------------------------------------------ drawing
def project(K: np.ndarray, cam_to_world: np.ndarray, p: np.ndarray) -> tuple[float, float] | None:
    """Pixel (column, row) of world point ``p`` (OpenCV camera axes), None behind the camera."""
    R, t = cam_to_world[:3, :3], cam_to_world[:3, 3]
    pc = R.T @ (np.asarray(p, float) - t)
    if pc[2] <= 1e-6:
        return None
    uvw = K @ pc
    return float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])


@functools.lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:        # Pillow < 10.1: the bitmap font
        return ImageFont.load_default()


def compose(ep: EpisodeFrames, i: int, *, title: str = "") -> np.ndarray:
    """Frame ``i`` of ``ep`` as one image: [front with targets and outcome | left wrist | right wrist],
    padded to multiples of 16 (H.264 macroblocks)."""
    from PIL import Image, ImageDraw
    panels = ep.frames[i]
    names = [c for c in PANELS if c in panels]
    h = max(panels[c].shape[0] for c in names)
    scale = max(1, int(np.ceil(MIN_PANEL / h)))
    if all(panels[c].shape[0] == h for c in names):       # the usual case: integer nearest upscaling
        tiles = [np.repeat(np.repeat(panels[c], scale, 0), scale, 1) for c in names]
    else:
        tiles = [np.asarray(Image.fromarray(panels[c]).resize(
            (round(panels[c].shape[1] * scale * h / panels[c].shape[0]), scale * h), Image.NEAREST)) for c in names]
    W = sum(t.shape[1] for t in tiles)
    H = max(t.shape[0] for t in tiles)
    W16, H16 = -(-W // 16) * 16, -(-H // 16) * 16
    arr = np.zeros((H16, W16, 3), np.uint8)
    x = 0
    for t in tiles:
        arr[:t.shape[0], x:x + t.shape[1]] = t
        x += t.shape[1]
    fs = max(11, H // 14)
    status = "success" if ep.success else f"failure: {ep.failure}"
    box = _text_box((status, title) if title else (status,), ep.success, fs)
    bh, bw = min(box.shape[0], H16), min(box.shape[1], W16)
    arr[:bh, :bw] = box[:bh, :bw]                      # the outcome in the corner (rendered once per episode)
    targets = ep.targets[i] if "front" in panels else {}
    if not targets:
        return arr
    canvas = Image.fromarray(arr)                      # this frame's keyframe targets (the action taken from it)
    draw = ImageDraw.Draw(canvas)
    font = _font(fs)
    K, T = ep.cams[i]
    k = tiles[0].shape[1] / panels["front"].shape[1]
    for arm, p in targets.items():
        uv = project(K, T, p)
        if uv is None:
            continue
        u, v = (uv[0] + 0.5) * k, (uv[1] + 0.5) * k
        r = max(4, fs // 2)
        col = ARM_COLOURS.get(arm, (255, 255, 0))
        draw.ellipse((u - r, v - r, u + r, v + r), outline=col, width=3)
        draw.line((u - 2 * r, v, u + 2 * r, v), fill=col, width=2)
        draw.line((u, v - 2 * r, u, v + 2 * r), fill=col, width=2)
        draw.text((u + r + 2, v - r - 2), arm[0].upper(), fill=col, font=font)
    return np.asarray(canvas)


@functools.lru_cache(maxsize=64)
def _text_box(lines: tuple[str, ...], success: bool, fs: int) -> np.ndarray:
    """The corner's text on black: the outcome (green success, red failure cause), then the title."""
    from PIL import Image, ImageDraw
    font = _font(fs)
    pad = 3
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    boxes = [probe.textbbox((0, 0), line, font=font) for line in lines]
    w = max(b[2] for b in boxes) + 3 * pad
    h = sum(b[3] + 2 * pad for b in boxes) + pad
    img = Image.new("RGB", (w, h), (0, 0, 0))
    draw = ImageDraw.Draw(img)
    y = pad
    for j, (line, b) in enumerate(zip(lines, boxes)):
        colour = ((60, 220, 60) if success else (255, 70, 70)) if j == 0 else (230, 230, 230)
        draw.text((pad, y), line, fill=colour, font=font)
        y += b[3] + 2 * pad
    return np.asarray(img)


def _crop_grid(runner, pred: Prediction):
    """The crop grid the runner voxelized for this prediction (``Runner.voxel_grid``)."""
    return runner.voxel_grid(pred.obs, pred.bounds)


def episode_stem(ep: EpisodeFrames) -> str:
    return f"ep{ep.index:03d}_seed{ep.seed}_{'success' if ep.success else ep.failure}"


#: the episode videos' encoder settings: fast, at imageio's default quality (CRF 25)
FAST_H264 = ("-preset", "ultrafast", "-movflags", "+faststart")


def write_mp4(path: str, frames, fps: float, *, macro_block_size: int = 16, quality: float | None = 5,
              output_params=FAST_H264) -> str:
    """Frames (H, W, 3) uint8 of equal size, multiples of ``macro_block_size`` (imageio resizes
    others), as H.264 (yuv420p) MP4, atomically. ``quality`` is imageio's 0-10 (None: leave the
    rate control to ``output_params``, e.g. ``-crf``)."""
    import imageio.v2 as imageio
    with atomic_path(path, suffix=".mp4") as tmp:
        w = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                               macro_block_size=macro_block_size, ffmpeg_log_level="error", quality=quality,
                               output_params=list(output_params))
        try:
            for f in frames:
                w.append_data(f)
        finally:
            w.close()
    return path


def _write_png(path: str, img: np.ndarray) -> None:
    from PIL import Image
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(img).save(tmp, format="PNG")


def voxel_views(occupied: np.ndarray, rgb: np.ndarray, scale: int | None = None) -> np.ndarray:
    """Three orthographic views of a voxel grid (indexed x, y, z) side by side: from above, from
    the front camera's side (-x) and from the right arm's side (-y): each pixel the colour of the first
    occupied voxel along the view, darker the farther it is, white where the ray hits nothing.
    Milliseconds at 50^3 (matplotlib's 3-D voxels take seconds a grid)."""
    V = occupied.shape[0]
    scale = scale or max(1, round(200 / V))                              # ~200 px a view
    col = np.moveaxis(np.clip(np.asarray(rgb, np.float32), 0, 1), 0, -1)          # (x, y, z, 3)

    def view(occ: np.ndarray, colours: np.ndarray) -> np.ndarray:
        # occ (a, b, depth) with depth 0 nearest the viewer -> (a, b, 3)
        hit = occ.any(axis=2)
        first = occ.argmax(axis=2)
        a, b = np.indices(hit.shape)
        c = colours[a, b, first] * (1.0 - 0.45 * first / max(V - 1, 1))[..., None]
        return np.where(hit[..., None], c, 1.0)

    top = view(occupied[:, :, ::-1], col[:, :, ::-1])                 # (x, y): looking down
    top = np.rot90(top, 1)                                            # rows: +y up, columns: x
    front = view(np.transpose(occupied, (2, 1, 0))[::-1], np.transpose(col, (2, 1, 0, 3))[::-1])   # rows z (up), cols y
    front = front[:, ::-1]                                            # +y to the left, as the camera sees it
    side = view(np.transpose(occupied, (2, 0, 1))[::-1], np.transpose(col, (2, 0, 1, 3))[::-1])     # rows z, cols x
    gap = np.ones((V, 1, 3), np.float32)
    img = np.concatenate([top, gap, front, gap, side], axis=1)
    img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    return (img * 255).astype(np.uint8)


def write_episode(ep: EpisodeFrames, out_dir: str, *, task: str, method: str, runner=None,
                  voxels: bool = True) -> dict:
    """Writes the episode's files (module doc) into ``out_dir``; returns its entry (absolute paths)."""
    os.makedirs(out_dir, exist_ok=True)
    stem = episode_stem(ep)
    ends: dict[int, np.ndarray] = {}

    def frames():                 # composed one at a time (an episode has hundreds of frames)
        for i in range(len(ep.frames)):
            f = compose(ep, i, title=f"{method}, episode {ep.index}")
            if i in (0, len(ep.frames) - 1):
                ends[i] = f
            yield f
    mp4 = write_mp4(os.path.join(out_dir, stem + ".mp4"), frames(), ep.fps)
    first, last = os.path.join(out_dir, stem + "_first.png"), os.path.join(out_dir, stem + "_last.png")
    _write_png(first, ends[0])
    _write_png(last, ends[len(ep.frames) - 1])
    vox = []
    if voxels and runner is not None and ep.predictions:
        vdir = os.path.join(out_dir, stem + "_voxels")
        os.makedirs(vdir, exist_ok=True)
        for j, p in enumerate(ep.predictions):
            name = f"k{j:02d}_{'+'.join(p.arms)}"
            grid = _crop_grid(runner, p)
            g = grid.numpy() if hasattr(grid, "numpy") else np.asarray(grid)
            with atomic_path(os.path.join(vdir, name + ".npz"), suffix=".npz") as tmp:
                np.savez_compressed(tmp, occupied=g[9] > 0, rgb=np.clip(np.rint(g[3:6] * 255), 0, 255).astype(np.uint8),
                                    lo=np.asarray(getattr(p.bounds, "lo", ()), float),
                                    hi=np.asarray(getattr(p.bounds, "hi", ()), float))
            _write_png(os.path.join(vdir, name + ".png"), voxel_views(g[9] > 0, g[3:6]))
            vox.append(os.path.join(vdir, name + ".png"))
    entry = {"episode": ep.index, "seed": ep.seed, "acting_arm": ep.acting_arm, "success": ep.success,
             "failure": ep.failure, "frames": len(ep.frames), "fps": ep.fps, "every": ep.every, "task": task,
             "method": method, "video": mp4, "first": first, "last": last, "voxels": vox}
    if ep.replay is not None:
        entry.update(replayed=True, replay_matches=bool(ep.replay["matches"]))
        if not ep.replay["matches"]:
            entry["evaluation_failure"] = ep.replay["evaluation_failure"]
    side = {**entry, **{k: os.path.relpath(entry[k], out_dir) for k in ("video", "first", "last")},
            "voxels": [os.path.relpath(v, out_dir) for v in vox]}
    entry["sidecar"] = atomic_write(os.path.join(out_dir, stem + ".json"), json.dumps(side, indent=1))
    return entry


def remove_video(entry: dict, root: str = "") -> None:
    """Deletes a written episode's files (``entry``'s paths, relative to ``root`` when relative)."""
    import shutil
    for k in ("video", "first", "last", "sidecar"):
        if entry.get(k):
            p = os.path.join(root, entry[k])
            if os.path.exists(p):
                os.remove(p)
    if entry.get("video"):
        shutil.rmtree(os.path.join(root, entry["video"][:-4] + "_voxels"), ignore_errors=True)


def relative(entry: dict, root: str) -> dict:
    """``entry`` with its paths relative to ``root`` (a record's)."""
    out = dict(entry)
    for k in ("video", "first", "last", "sidecar"):
        if out.get(k):
            out[k] = os.path.relpath(out[k], root)
    out["voxels"] = [os.path.relpath(v, root) for v in out.get("voxels", [])]
    return out
