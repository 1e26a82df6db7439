"""Seeing what a policy did: the frames of evaluation episodes, written as MP4.

``RecordingEnv(env, runner)`` wraps a ``tasks.env.BimanualEnv`` for the evaluation loop (runners
need no change): it keeps every observation the env returns (``reset``, ``step``) and the keyframe
targets of each action (the ``PoseAction`` positions the runner returned, per arm). A runner that
drives the executor itself (the scripted expert) gets a frame after each of its keyframes; one
that steps the scene directly (noop) gets its first and last frames. ``finish`` closes an
episode into an ``EpisodeFrames``.

``VideoKeeper(k)`` keeps at most ``k`` episodes while they come: failures first (the earliest),
then successes (the earliest), so memory holds k + 1 episodes at most.

``write_episode(ep, out_dir, ...)`` writes, each atomically (temporary name, then renamed):

- ``<stem>.mp4``: per frame the front camera, each arm's predicted keyframe target projected into
  it (left blue, right orange: the target of the action taken from that frame), the outcome in the
  corner (success, or the failure cause), and the wrist cameras beside it; H.264 (yuv420p) through
  ``imageio``'s ffmpeg (the ``imageio-ffmpeg`` wheel's binary);
- ``<stem>_first.png`` and ``<stem>_last.png``: the first and last composed frames;
- ``<stem>_voxels/k<NN>_<arm>.png``: for voxel-grid keyframe methods (a runner with a crop
  ``bounds`` and ``config.voxel_size``), the cropped grid of each prediction, recomputed from the
  observation the prediction was made from with the runner's own perception functions and drawn as
  three orthographic views (``voxel_views``: top, front, side; ``harness show`` draws the same grid
  in 3-D, seconds a grid), plus ``k<NN>_<arm>.npz`` (the grid's
  occupancy, RGB as uint8 and the crop's ``lo``/``hi`` corners);
- ``<stem>.json``: what the page builder (``reports/html.py``) reads: the episode's index, seed,
  arm, outcome, frame count, fps and the file names above (relative to the folder).
"""
from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field

import numpy as np

from tasks.atomic import atomic_path, atomic_write

#: the video's panels, left to right (those the evaluation's cameras have)
PANELS = ("front", "left_wrist", "right_wrist")
ARM_COLOURS = {"left": (40, 120, 255), "right": (255, 140, 0)}
KEYFRAME_FPS = 2.0        # a frame per keyframe motion: slow enough to follow
CONTROL_FPS = 15.0        # a frame per control step (joint-space methods)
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
    keyframes: bool = False

    @property
    def priority(self) -> tuple[bool, int]:
        """Failures first, then the earliest."""
        return (self.success, self.index)


class _RecordingExecutor:
    """The executor of a runner that drives it itself: a frame after each keyframe motion."""

    def __init__(self, rec: "RecordingEnv", executor):
        object.__setattr__(self, "_rec", rec)
        object.__setattr__(self, "_ex", executor)

    def __getattr__(self, name):
        return getattr(self._ex, name)

    def __setattr__(self, name, value):
        setattr(self._ex, name, value)

    def execute_keyframe(self, actions, *a, **kw):
        self._rec._mark(actions)
        rep = self._ex.execute_keyframe(actions, *a, **kw)
        self._rec._capture(self._rec._env.observe())
        return rep


class RecordingEnv:
    """A ``BimanualEnv`` that keeps the current episode's frames (everything else is the env's)."""

    def __init__(self, env, runner=None):
        object.__setattr__(self, "_env", env)
        object.__setattr__(self, "_runner", runner)
        self._begin()

    # everything not recorded is the env's own (reads and writes: run_expert sets env.failure)
    def __getattr__(self, name):
        return getattr(self._env, name)

    def __setattr__(self, name, value):
        if name.startswith("_"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._env, name, value)

    @property
    def executor(self):
        ex = self._env.executor
        return None if ex is None else _RecordingExecutor(self, ex)

    def _begin(self) -> None:
        self._frames, self._cams, self._targets, self._preds = [], [], [], []
        self._last_obs = None
        self._keyframes = False

    def _capture(self, obs) -> None:
        self._frames.append({c: obs.cameras[c].rgb for c in PANELS if c in obs.cameras})
        cam = obs.cameras.get("front") or next(iter(obs.cameras.values()))
        self._cams.append((np.asarray(cam.intrinsics, float), np.asarray(cam.extrinsics, float)))
        self._targets.append({})
        self._last_obs = obs.rendered()          # its crop grid is recomputed after the episode

    def _mark(self, action) -> None:
        """The keyframe targets of ``action`` (taken from the latest frame)."""
        from tasks.types import PoseAction
        pose = {a: x for a, x in (action or {}).items() if isinstance(x, PoseAction)}
        if not pose or not self._frames:
            return
        self._keyframes = True
        self._targets[-1] = {a: np.asarray(x.position, float) for a, x in pose.items()}
        bounds = getattr(self._runner, "bounds", None)
        if bounds is not None and hasattr(getattr(self._runner, "config", None), "voxel_size"):
            self._preds.append(Prediction(len(self._frames) - 1, tuple(sorted(pose)), self._last_obs, bounds))

    def reset(self, *, seed=None, options=None):
        obs, info = self._env.reset(seed=seed, options=options)
        self._begin()
        self._capture(obs)
        return obs, info

    def step(self, action):
        self._mark(action)
        out = self._env.step(action)
        self._capture(out[0])
        return out

    def finish(self, index: int, result) -> EpisodeFrames:
        """The episode just run (``result``: its ``EpisodeResult``); the final state is captured
        when the last frame is older (a runner that stepped the scene itself)."""
        scene = self._env.scene
        if scene is not None and (self._last_obs is None or self._last_obs.timestep != scene.timestep):
            self._capture(self._env.observe())
        ep = EpisodeFrames(index=index, seed=int(result.seed), acting_arm=str(result.acting_arm),
                           success=bool(result.success), failure=str(result.failure), frames=self._frames,
                           cams=self._cams, targets=self._targets, predictions=self._preds,
                           keyframes=self._keyframes)
        self._begin()
        return ep


class VideoKeeper:
    """At most ``k`` episodes, failures first (see the module doc)."""

    def __init__(self, k: int):
        self.k = int(k)
        self.kept: list[EpisodeFrames] = []

    def offer(self, ep: EpisodeFrames) -> None:
        if self.k <= 0:
            return
        self.kept.append(ep)
        self.kept.sort(key=lambda e: e.priority)
        del self.kept[self.k:]

    def episodes(self) -> list[EpisodeFrames]:
        return sorted(self.kept, key=lambda e: e.index)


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
    """The crop grid the runner voxelized for this prediction (its cameras, bounds and size)."""
    from methods.perception import fuse_cameras, voxelize
    cfg = runner.config
    names = [c for c in getattr(cfg, "cameras", pred.obs.cameras) if c in pred.obs.cameras]
    cloud = fuse_cameras({c: pred.obs.cameras[c] for c in names})
    return voxelize(cloud.points, cloud.colours, pred.bounds, cfg.voxel_size)


def episode_stem(ep: EpisodeFrames) -> str:
    return f"ep{ep.index:03d}_seed{ep.seed}_{'success' if ep.success else ep.failure}"


def write_mp4(path: str, frames, fps: float) -> str:
    """Frames (H, W, 3) uint8 of equal size, multiples of 16, as H.264 MP4, atomically."""
    import imageio.v2 as imageio
    with atomic_path(path, suffix=".mp4") as tmp:
        w = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                               macro_block_size=16, ffmpeg_log_level="error",
                               output_params=["-preset", "ultrafast", "-movflags", "+faststart"])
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
    frames = [compose(ep, i, title=f"{method}, episode {ep.index}") for i in range(len(ep.frames))]
    fps = KEYFRAME_FPS if ep.keyframes or len(frames) < 30 else CONTROL_FPS
    mp4 = write_mp4(os.path.join(out_dir, stem + ".mp4"), frames, fps)
    first, last = os.path.join(out_dir, stem + "_first.png"), os.path.join(out_dir, stem + "_last.png")
    _write_png(first, frames[0])
    _write_png(last, frames[-1])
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
             "failure": ep.failure, "frames": len(frames), "fps": fps, "task": task, "method": method,
             "video": mp4, "first": first, "last": last, "voxels": vox}
    side = {**entry, **{k: os.path.relpath(entry[k], out_dir) for k in ("video", "first", "last")},
            "voxels": [os.path.relpath(v, out_dir) for v in vox]}
    entry["sidecar"] = atomic_write(os.path.join(out_dir, stem + ".json"), json.dumps(side, indent=1))
    return entry


def write_videos(keeper: VideoKeeper, out_dir: str, *, task: str, method: str, runner=None,
                 voxels: bool = True) -> list[dict]:
    return [write_episode(ep, out_dir, task=task, method=method, runner=runner, voxels=voxels)
            for ep in keeper.episodes()]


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
