"""Demos and evaluation episodes as a LeRobotDataset (codebase version v3.0, the layout that
``lerobot-dataset`` 0.4.4 reads), and such a dataset back into demo files.

Written with pyarrow and imageio's ffmpeg (``harness.evaluation.video.write_mp4``), so the
export needs nothing beyond this project's own pins; ``tests/test_lerobot.py`` loads what it
writes with lerobot-dataset's own ``LeRobotDataset`` in a separate venv (``make lerobot-venv``).

Layout of ``DIR`` (one dataset)::

    meta/info.json                        codebase_version v3.0, fps (the control rate), features, splits
    meta/stats.json                       min, max, mean, std, count, q01..q99 per feature
    meta/tasks.parquet                    the language goals (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, where its rows and video
                                          frames are, and this project's episode metadata (below)
    meta/voxactb.json                     the source: task versions, demo schema, the demo files' attributes
    data/chunk-000/file-000.parquet       one row per control step
    videos/observation.images.<camera>/chunk-000/file-000.mp4   every episode of that camera, one
                                          after the other (H.264, yuv420p)
    README.md                             the dataset card

Frame features: ``observation.images.<camera>`` (video, H x W x 3) for every recorded camera;
``observation.state`` (float32, 48: per arm, left then right, the joint positions (7), joint
velocities (7), gripper open (1), finger positions (2) and gripper pose (7: xyz, quaternion xyzw));
``action`` (float32, 16: per arm the commanded joint targets (7) and gripper command (1), the
joint-space action that per-step policies learn); ``action.collide`` (bool, 2: per arm, the
collide flag of the keyframe motion under way); LeRobot's ``timestamp``, ``frame_index``,
``episode_index``, ``index`` and ``task_index``. Frame t is the observation before action t, as
in the demo files. Only what a robot has: no depth (no lossless video stream for it; see the
card), no segmentation (the simulator-mask stand-in), no object position (privileged).

Episode metadata (columns of the episodes table): ``task_name``, ``task_version``, ``sim``,
``split``, ``seed``, ``acting_arm``, ``keyframes.left`` / ``keyframes.right`` (frame indices),
``variation`` (the task's variation as JSON: colour, scale, appearance, position, ...) with
``variation.colour``, ``variation.scale`` and ``variation.appearance`` beside it; an evaluation's
episodes add ``method``, ``success`` and ``failure``.

``import_dataset`` reads such a dataset (ours, or one recorded in the same features) back into
demo files (``tasks/demos.py``'s layout, without the fields above that it does not hold), one per
task and split; a dataset whose features differ is refused with one line naming the feature."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from tasks.atomic import TMP_PREFIX

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "bimanual_panda"
CHUNK = "chunk-000/file-000"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
ARMS = ("left", "right")
STATE_FIELDS = (("joint_positions", 7), ("joint_velocities", 7), ("gripper_open", 1), ("finger_positions", 2),
                ("gripper_pose", 7))
ACTION_FIELDS = (("joint_positions", 7), ("gripper_open", 1))
POSE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: what the demo files hold and an export leaves out (see the module doc)
OMITTED = ("cameras/<camera>/depth", "cameras/<camera>/seg", "cameras/<camera>/intrinsics",
           "cameras/<camera>/extrinsics", "object_position", "object_ids")
#: the encoder: H.264 at CRF 18, a keyframe every 2 frames (LeRobot's own GOP: fast random access)
H264_PARAMS = ("-preset", "veryfast", "-crf", "18", "-g", "2", "-movflags", "+faststart")
STATS_FRAMES = 400          # video frames sampled per camera for the image statistics


class LeRobotFormatError(ValueError):
    """Input that cannot be exported or imported; the message is one line naming the field."""


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def _field_names(arm: str, name: str, n: int) -> list[str]:
    if n == 1:
        return [f"{arm}.{name}"]
    if name == "gripper_pose":
        return [f"{arm}.{name}.{p}" for p in POSE_NAMES]
    return [f"{arm}.{name}.{i}" for i in range(n)]


def state_names() -> list[str]:
    return [x for a in ARMS for name, n in STATE_FIELDS for x in _field_names(a, name, n)]


def action_names() -> list[str]:
    return [x for a in ARMS for name, n in ACTION_FIELDS for x in _field_names(a, name, n)]


def frame_features(cameras, image_size: int, fps: int) -> dict:
    """The ``features`` of ``meta/info.json``."""
    feats: dict = {}
    for c in cameras:
        feats[image_key(c)] = {
            "dtype": "video", "shape": [image_size, image_size, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": image_size, "video.width": image_size, "video.codec": "h264",
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                     "video.channels": 3, "has_audio": False}}
    feats["observation.state"] = {"dtype": "float32", "shape": [len(state_names())], "names": state_names()}
    feats["action"] = {"dtype": "float32", "shape": [len(action_names())], "names": action_names()}
    feats["action.collide"] = {"dtype": "bool", "shape": [len(ARMS)], "names": list(ARMS)}
    for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                  ("index", "int64"), ("task_index", "int64")):
        feats[k] = {"dtype": dt, "shape": [1], "names": None}
    return feats


# ------------------------------------------------------------------ export
@dataclass
class SourceEpisode:
    """One episode of a demo file (``tasks/demos.py``'s layout) to export, with metadata to add."""
    path: str
    group: str                              # "episode_003"
    extra: dict = field(default_factory=dict)


def demo_episodes(paths: list[str]) -> list[SourceEpisode]:
    """Every episode of every demo file, in file order."""
    import h5py

    from tasks.demos import SchemaError, check_schema
    out = []
    for p in paths:
        try:
            with h5py.File(p, "r") as f:
                check_schema(f, p)
                out += [SourceEpisode(p, k) for k in sorted(f) if k.startswith("episode_")]
        except SchemaError as e:
            raise LeRobotFormatError(str(e)) from None
        except OSError as e:
            raise LeRobotFormatError(f"{p}: not a demo file ({e})") from None
    if not out:
        raise LeRobotFormatError(f"no episodes in {', '.join(paths)}")
    return out


def _file_meta(paths) -> tuple[dict, dict]:
    """Each file's attributes; the features they share (cameras, image size, control rate), else
    LeRobotFormatError naming the file and field."""
    import h5py
    metas, shared = {}, None
    for p in paths:
        with h5py.File(p, "r") as f:
            a = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
        a = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in a.items()}
        metas[p] = a
        mine = {"cameras": json.loads(a["cameras"]), "image_size": int(a["image_size"]),
                "control_hz": int(a["control_hz"])}
        if shared is None:
            shared, first = mine, p
        for k in mine:
            if mine[k] != shared[k]:
                raise LeRobotFormatError(f"{p}: {k} {mine[k]} differs from {os.path.basename(first)}'s {shared[k]}; "
                                         f"one dataset has one set of features (export them separately)")
    return metas, shared


def _stats(x: np.ndarray, axes) -> dict:
    x = np.asarray(x, np.float64)
    out = {"min": x.min(axes), "max": x.max(axes), "mean": x.mean(axes), "std": x.std(axes),
           "count": np.array([x.shape[0]])}
    q = np.quantile(x, QUANTILES, axis=axes)
    out.update({f"q{int(round(p * 100)):02d}": q[i] for i, p in enumerate(QUANTILES)})
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def _task_version(task: str) -> int:
    from tasks.registry import get_task
    return int(get_task(task).version)


def write_dataset(episodes: list[SourceEpisode], out_dir: str, *, source: str, card_note: str = "",
                  progress=None) -> dict:
    """Writes ``episodes`` as one LeRobot dataset at ``out_dir`` (module doc): built in a
    temporary folder beside it and renamed into place, so ``out_dir`` is complete or absent.
    ``out_dir`` must not exist, or be empty. Returns a summary (episodes, frames, bytes, files).
    ``source``: "demos" or "eval" (named in the card)."""
    import h5py
    import pyarrow as pa
    import pyarrow.parquet as pq

    from harness.evaluation.video import write_mp4
    from tasks.demos import SCHEMA_VERSION
    out_dir = os.path.abspath(out_dir)
    if os.path.exists(out_dir) and (not os.path.isdir(out_dir) or os.listdir(out_dir)):
        raise LeRobotFormatError(f"--out: {out_dir} exists and is not an empty folder (a dataset is written whole)")
    if not episodes:
        raise LeRobotFormatError("no episodes to export")
    paths = list(dict.fromkeys(e.path for e in episodes))
    metas, shared = _file_meta(paths)
    cams, size, fps = shared["cameras"], shared["image_size"], shared["control_hz"]
    if size % 2:
        raise LeRobotFormatError(f"image_size: {size} is odd; H.264 (yuv420p) needs an even frame size")
    # episodes grouped by split (the order of first appearance), file order within a split
    order = list(dict.fromkeys(metas[e.path]["split"] for e in episodes))
    episodes = sorted(episodes, key=lambda e: order.index(metas[e.path]["split"]))
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=TMP_PREFIX + "lerobot-", dir=parent)
    try:
        tasks: dict[str, int] = {}
        rows: dict[str, list] = {k: [] for k in ("observation.state", "action", "action.collide", "timestamp",
                                                 "frame_index", "episode_index", "index", "task_index")}
        ep_rows: list[dict] = []
        lengths: list[int] = []
        total = 0
        splits: dict[str, list[int]] = {}
        for i, e in enumerate(episodes):
            m = metas[e.path]
            with h5py.File(e.path, "r") as f:
                g = f[e.group]
                T = int(g[f"arms/{ARMS[0]}/joint_positions"].shape[0])
                state = np.concatenate([np.asarray(g[f"arms/{a}/{name}"][()], np.float64).reshape(T, n)
                                        for a in ARMS for name, n in STATE_FIELDS], 1).astype(np.float32)
                act = np.concatenate([np.asarray(g[f"actions/{a}/{name}"][()], np.float64).reshape(T, n)
                                      for a in ARMS for name, n in ACTION_FIELDS], 1).astype(np.float32)
                collide = np.stack([np.asarray(g[f"actions/{a}/collide"][()], bool) for a in ARMS], 1)
                attrs = dict(g.attrs)
                kfs = {a: [int(k) for k in g[f"keyframes/{a}"][()]] for a in ARMS}
                for c in cams:
                    if f"cameras/{c}/rgb" not in g:
                        raise LeRobotFormatError(f"{e.path}: {e.group} has no camera {c!r}")
            goal = str(attrs["goal"])
            ti = tasks.setdefault(goal, len(tasks))
            rows["observation.state"].append(state)
            rows["action"].append(act)
            rows["action.collide"].append(collide)
            rows["timestamp"].append((np.arange(T) / fps).astype(np.float32))
            rows["frame_index"].append(np.arange(T, dtype=np.int64))
            rows["episode_index"].append(np.full(T, i, np.int64))
            rows["index"].append(np.arange(total, total + T, dtype=np.int64))
            rows["task_index"].append(np.full(T, ti, np.int64))
            var = json.loads(attrs.get("variation", "{}"))
            ep = {"episode_index": i, "tasks": [goal], "length": T,
                  "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": total, "dataset_to_index": total + T}
            for c in cams:
                ep.update({f"videos/{image_key(c)}/chunk_index": 0, f"videos/{image_key(c)}/file_index": 0,
                           f"videos/{image_key(c)}/from_timestamp": total / fps,
                           f"videos/{image_key(c)}/to_timestamp": (total + T) / fps})
            ep.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                       "task_name": str(m["task"]), "task_version": _task_version(str(m["task"])),
                       "sim": str(m.get("sim", "pybullet")), "split": str(m["split"]), "seed": int(attrs["seed"]),
                       "acting_arm": str(attrs["acting_arm"]), "keyframes.left": kfs["left"],
                       "keyframes.right": kfs["right"], "variation": str(attrs.get("variation", "{}")),
                       "variation.colour": str(var.get("colour", "")), "variation.scale": float(var.get("scale", 1.0)),
                       "variation.appearance": str(var.get("appearance", "")),
                       "source_file": os.path.basename(e.path), "source_episode": e.group})
            ep.update(e.extra)
            ep_rows.append(ep)
            splits.setdefault(str(m["split"]), []).append(i)
            lengths.append(T)
            total += T
        # the frames table
        cols = {k: np.concatenate(v) for k, v in rows.items()}
        arrays, fields = [], []
        for k in ("observation.state", "action", "action.collide"):
            x = cols[k]
            typ = pa.bool_() if x.dtype == bool else pa.float32()
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1), typ), x.shape[1]))
            fields.append(pa.field(k, pa.list_(typ, x.shape[1])))
        for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            arrays.append(pa.array(cols[k]))
            fields.append(pa.field(k, arrays[-1].type))
        data_path = os.path.join(tmp, DATA_PATH.format(chunk_index=0, file_index=0))
        os.makedirs(os.path.dirname(data_path))
        pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), data_path, compression="snappy")
        stats = {k: _stats(cols[k], 0) for k in ("observation.state", "action", "timestamp", "frame_index",
                                                 "episode_index", "index", "task_index")}
        stats["action.collide"] = _stats(cols["action.collide"].astype(np.float64), 0)
        # the videos: every episode of a camera in one stream; a sample of frames for the statistics
        every = max(1, total // STATS_FRAMES)
        for c in cams:
            sample: list[np.ndarray] = []

            def frames(c=c, sample=sample) -> Iterator[np.ndarray]:
                n = 0
                for e in episodes:
                    with h5py.File(e.path, "r") as f:
                        rgb = f[e.group][f"cameras/{c}/rgb"][()]
                    for fr in rgb:
                        if n % every == 0:
                            sample.append(fr[::2, ::2])
                        n += 1
                        yield fr
                if progress:
                    progress(c)
            vpath = os.path.join(tmp, VIDEO_PATH.format(video_key=image_key(c), chunk_index=0, file_index=0))
            os.makedirs(os.path.dirname(vpath))
            write_mp4(vpath, frames(), fps, macro_block_size=2, quality=None, output_params=H264_PARAMS)
            px = np.stack(sample).astype(np.float64) / 255.0           # (N, h, w, 3)
            st = _stats(px.transpose(0, 3, 1, 2), (0, 2, 3))
            stats[image_key(c)] = {k: (np.asarray(v).reshape(3, 1, 1).tolist() if k != "count" else [len(sample)])
                                   for k, v in st.items()}
        # the episodes and tasks tables
        ep_path = os.path.join(tmp, "meta", "episodes", CHUNK + ".parquet")
        os.makedirs(os.path.dirname(ep_path))
        pq.write_table(pa.Table.from_pylist(ep_rows), ep_path)
        import pandas as pd
        pd.DataFrame({"task_index": list(tasks.values())}, index=list(tasks)).to_parquet(
            os.path.join(tmp, "meta", "tasks.parquet"))
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "total_episodes": len(episodes),
                "total_frames": total, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
                "video_files_size_in_mb": 200, "fps": fps,
                "splits": {s: f"{ix[0]}:{ix[-1] + 1}" for s, ix in splits.items()},
                "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": frame_features(cams, size, fps)}
        _json(os.path.join(tmp, "meta", "info.json"), info)
        _json(os.path.join(tmp, "meta", "stats.json"), stats)
        task_versions = {str(metas[p]["task"]): _task_version(str(metas[p]["task"])) for p in paths}
        prov = {"format": "voxactb-lerobot", "format_version": 1, "source": source, "demo_schema": SCHEMA_VERSION,
                "tasks": task_versions, "cameras": cams, "image_size": size, "control_hz": fps,
                "state_names": state_names(), "action_names": action_names(), "omitted": list(OMITTED),
                "video_encoder": ["libx264", "yuv420p", *H264_PARAMS],
                "files": [{"name": os.path.basename(p),
                           **{k: metas[p][k] for k in sorted(metas[p]) if k not in ("cameras",)}} for p in paths]}
        _json(os.path.join(tmp, "meta", "voxactb.json"), prov)
        with open(os.path.join(tmp, "README.md"), "w") as f:
            f.write(dataset_card(info, prov, card_note))
        nbytes = sum(os.path.getsize(os.path.join(d, n)) for d, _, ns in os.walk(tmp) for n in ns)
        if os.path.isdir(out_dir):
            os.rmdir(out_dir)                       # empty (checked above)
        os.replace(tmp, out_dir)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp)
    return {"dataset": out_dir, "episodes": len(episodes), "frames": total, "tasks": len(tasks), "cameras": cams,
            "splits": info["splits"], "bytes": nbytes}


def _json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)


def dataset_card(info: dict, prov: dict, note: str = "") -> str:
    """The dataset card (README.md): LeRobot's front matter, then what the data is and is not."""
    tasks = ", ".join(f"{t} (task version {v})" for t, v in sorted(prov["tasks"].items()))
    src = ("scripted-expert demonstrations" if prov["source"] == "demos" else "evaluation episodes (successes and "
           "failures; each episode's `success` and `failure` are in the episodes table)")
    return f"""---
license: mit
tags:
- LeRobot
- bimanual
- voxactb-bench
task_categories:
- robotics
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# VoxAct-B bench: {tasks}

{src.capitalize()} of two Franka Pandas on {tasks}, recorded by the VoxAct-B bench
(`harness demos` / `harness eval`) from demo files of demo schema {prov["demo_schema"]}, and written in
LeRobotDataset format {info["codebase_version"]} by `harness export --format lerobot`. {note}

- robot: `{info["robot_type"]}` (left and right arm), simulator: {", ".join(sorted({str(f.get("sim", "pybullet")) for f in prov["files"]}))}
- {info["total_episodes"]} episodes, {info["total_frames"]} frames at {info["fps"]} fps (the control rate), splits {json.dumps(info["splits"])}
- cameras: {", ".join(prov["cameras"])} ({prov["image_size"]}x{prov["image_size"]} RGB, H.264 yuv420p at CRF 18: lossy, within a few grey levels)
- `observation.state` (48): per arm, left then right: joint positions (7), joint velocities (7), gripper open (1), finger positions (2), gripper pose (xyz + quaternion xyzw)
- `action` (16): per arm, the commanded joint targets (7) and gripper command (1); `action.collide` (2): the collide flag of the keyframe motion under way
- the task of each frame: the episode's language goal; episode metadata (the episodes table): `task_name`, `task_version`, `sim`, `split`, `seed`, `acting_arm`, `keyframes.left`, `keyframes.right`, `variation` (JSON: colour, scale, appearance, position, ...)

Not included: the demo files' depth and camera calibration (`{"`, `".join(prov["omitted"][:4])}`), the simulator-mask
segmentation and the object's position (privileged state). So this dataset trains joint-space
policies on images, states and actions, not policies that need depth or segmentation. `harness demos --from-lerobot DIR` turns it
back into demo files. The demo files' own attributes are in `meta/voxactb.json`.

## Dataset structure

[meta/info.json](meta/info.json):
```json
{json.dumps(info, indent=2)}
```
"""


def export_demo_files(paths: list[str], out_dir: str, progress=None) -> dict:
    """``harness export --format lerobot DEMOS.h5 ...``: every episode of the files, one dataset."""
    return write_dataset(demo_episodes(paths), out_dir, source="demos", progress=progress)


def run_demo_files(run_dir: str) -> list[str]:
    """A sweep run folder's recorded demo files (``RUN/datasets/<task>-v<N>/*.h5``)."""
    root = os.path.join(run_dir, "datasets")
    found = sorted(os.path.join(d, n) for d, _, ns in os.walk(root) for n in ns
                   if n.endswith(".h5") and not n.startswith(TMP_PREFIX))
    return found


# ------------------------------------------------------------------ import
def _read_parquets(folder: str):
    import pyarrow as pa
    import pyarrow.parquet as pq
    files = sorted(os.path.join(d, n) for d, _, ns in os.walk(folder) for n in ns if n.endswith(".parquet"))
    if not files:
        raise LeRobotFormatError(f"{folder}: no parquet files")
    return pa.concat_tables([pq.read_table(p) for p in files])


def check_features(info: dict, where: str) -> tuple[list[str], int]:
    """The dataset's cameras and image size, where its features are this project's (module doc);
    else LeRobotFormatError naming the feature."""
    from tasks.scene import CAMERA_NAMES, CONTROL_HZ
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise LeRobotFormatError(f"{where}: codebase_version {info.get('codebase_version')!r}, this reads "
                                 f"{CODEBASE_VERSION!r}")
    if info.get("fps") != CONTROL_HZ:
        raise LeRobotFormatError(f"{where}: fps {info.get('fps')!r}, the tasks' control rate is {CONTROL_HZ}")
    feats = info.get("features") or {}
    for key, names in (("observation.state", state_names()), ("action", action_names())):
        ft = feats.get(key)
        if ft is None:
            raise LeRobotFormatError(f"{where}: feature {key!r} missing")
        if ft.get("dtype") not in ("float32", "float64") or list(ft.get("shape", [])) != [len(names)]:
            raise LeRobotFormatError(f"{where}: feature {key!r} is {ft.get('dtype')} {list(ft.get('shape', []))}, "
                                     f"expected float32 [{len(names)}]")
        got = list(ft.get("names") or [])
        if got != names:
            bad = next((i for i, (a, b) in enumerate(zip(got, names)) if a != b), min(len(got), len(names)))
            raise LeRobotFormatError(f"{where}: feature {key!r} name {bad} is "
                                     f"{got[bad] if bad < len(got) else None!r}, expected {names[bad]!r}")
    cams, size = [], None
    for key, ft in feats.items():
        if ft.get("dtype") in ("video", "image"):
            cam = key.removeprefix("observation.images.")
            if not key.startswith("observation.images.") or cam not in CAMERA_NAMES:
                raise LeRobotFormatError(f"{where}: feature {key!r} is no camera of the tasks "
                                         f"(observation.images.<{'|'.join(CAMERA_NAMES)}>)")
            if ft["dtype"] != "video":
                raise LeRobotFormatError(f"{where}: feature {key!r} is stored as images; this reads videos")
            shape = list(ft.get("shape", []))
            if len(shape) != 3 or shape[2] != 3 or shape[0] != shape[1] or (size is not None and shape[0] != size):
                raise LeRobotFormatError(f"{where}: feature {key!r} has shape {shape}, expected [S, S, 3] with one "
                                         f"S for every camera")
            size = shape[0]
            cams.append(cam)
    if not cams:
        raise LeRobotFormatError(f"{where}: no camera feature (observation.images.<camera>)")
    return [c for c in CAMERA_NAMES if c in cams], int(size)


def _decode(path: str) -> np.ndarray:
    import imageio.v2 as imageio
    r = imageio.get_reader(path, format="FFMPEG")
    try:
        return np.stack([np.asarray(f) for f in r])
    finally:
        r.close()


def import_dataset(ds_dir: str, out_dir: str) -> list[dict]:
    """Writes one demo file per task and split of the LeRobot dataset at ``ds_dir`` into
    ``out_dir`` (atomically, each) and returns, per file, its path, task, split and episodes.
    Evaluation episodes that failed (``success`` False) are left out. The files hold what the
    dataset does (module doc): no depth, segmentation or object position; their ``absent``
    attribute lists those, and ``source`` is "lerobot"."""
    import h5py

    from tasks.atomic import atomic_path
    from tasks.demos import HAND_OVER_BUFFER, SCHEMA_VERSION
    from tasks.keyframes import ACTING_BUFFER, STABILIZING_BUFFER, keyframes
    from tasks.registry import TASK_NAMES
    from tasks.scene import CONTROL_HZ
    where = ds_dir.rstrip("/")
    info_path = os.path.join(ds_dir, "meta", "info.json")
    if not os.path.isfile(info_path):
        raise LeRobotFormatError(f"{where}: no meta/info.json (not a LeRobot dataset)")
    with open(info_path) as f:
        info = json.load(f)
    cams, size = check_features(info, where)
    eps = _read_parquets(os.path.join(ds_dir, "meta", "episodes")).to_pylist()
    for col in ("episode_index", "length", "dataset_from_index", "tasks", "task_name", "acting_arm"):
        if eps and col not in eps[0]:
            raise LeRobotFormatError(f"{where}: the episodes table has no column {col!r}")
    prov = {}
    if os.path.isfile(os.path.join(ds_dir, "meta", "voxactb.json")):
        with open(os.path.join(ds_dir, "meta", "voxactb.json")) as f:
            prov = json.load(f)
    files_meta = {m["name"]: m for m in prov.get("files", [])}
    split_of = {}
    for s, rng in (info.get("splits") or {}).items():
        a, b = (int(x) for x in str(rng).split(":"))
        split_of.update({i: s for i in range(a, b)})
    data = _read_parquets(os.path.join(ds_dir, "data"))
    idx = np.asarray(data.column("index").to_numpy())
    order = np.argsort(idx)

    def col(name, width, dtype):
        c = data.column(name).combine_chunks()
        return np.asarray(c.flatten().to_numpy(zero_copy_only=False), dtype).reshape(-1, width)[order]
    state = col("observation.state", len(state_names()), np.float64)
    action = col("action", len(action_names()), np.float64)
    collide = (col("action.collide", len(ARMS), bool) if "action.collide" in data.column_names
               else np.zeros((len(idx), len(ARMS)), bool))
    idx = idx[order]
    groups: dict[tuple[str, str], list[dict]] = {}
    skipped = 0
    for e in sorted(eps, key=lambda e: e["episode_index"]):
        if e.get("success") is False:
            skipped += 1
            continue
        task = e["task_name"]
        if task not in TASK_NAMES:
            raise LeRobotFormatError(f"{where}: episode {e['episode_index']} task_name {task!r}; known: "
                                     f"{', '.join(TASK_NAMES)}")
        if e["acting_arm"] not in ARMS:
            raise LeRobotFormatError(f"{where}: episode {e['episode_index']} acting_arm {e['acting_arm']!r}; "
                                     f"known: {', '.join(ARMS)}")
        split = str(e.get("split") or split_of.get(e["episode_index"], "train"))
        groups.setdefault((task, split), []).append(e)
    if not groups:
        raise LeRobotFormatError(f"{where}: no episodes to import" + (f" ({skipped} failed evaluation episodes "
                                                                      f"left out)" if skipped else ""))
    digest = hashlib.sha1(open(info_path, "rb").read()
                          + json.dumps(eps, sort_keys=True, default=str).encode()).hexdigest()[:10]
    start_of = {int(v): i for i, v in enumerate(idx)} if len(idx) else {}
    os.makedirs(out_dir, exist_ok=True)
    written = []
    frames_cache: dict[str, np.ndarray] = {}

    def video(key: str, e: dict) -> np.ndarray:
        rel = info["video_path"].format(video_key=key, chunk_index=int(e.get(f"videos/{key}/chunk_index", 0)),
                                        file_index=int(e.get(f"videos/{key}/file_index", 0)))
        p = os.path.join(ds_dir, rel)
        if p not in frames_cache:
            if not os.path.isfile(p):
                raise LeRobotFormatError(f"{where}: episode {e['episode_index']}: no video {rel}")
            frames_cache.clear()                 # one file decoded at a time
            frames_cache[p] = _decode(p)
        a = int(round(float(e.get(f"videos/{key}/from_timestamp", 0.0)) * info["fps"]))
        got = frames_cache[p][a:a + int(e["length"])]
        if len(got) != int(e["length"]) or got.shape[1:] != (size, size, 3):
            raise LeRobotFormatError(f"{where}: episode {e['episode_index']}: {rel} holds {len(got)} frames of "
                                     f"{tuple(got.shape[1:])} from frame {a}, expected {e['length']} of "
                                     f"{(size, size, 3)}")
        return got

    base = os.path.basename(os.path.normpath(ds_dir))
    for (task, split), group in sorted(groups.items()):
        name = f"{task}_{split}_n{len(group)}_lerobot_{digest}.h5"
        final = os.path.join(out_dir, name)
        src = files_meta.get(group[0].get("source_file", ""), {})
        with atomic_path(final, suffix=".h5") as tmp:
            with h5py.File(tmp, "w", track_order=True) as f:
                f.attrs.update(schema_version=SCHEMA_VERSION, task=task, split=split, num=len(group), seed=-1,
                               variations=src.get("variations", json.dumps({})),
                               sim=str(group[0].get("sim") or src.get("sim", "pybullet")),
                               cameras=json.dumps(cams), control_hz=CONTROL_HZ, image_size=size, retries=0,
                               episodes=len(group), source="lerobot", lerobot_dataset=base,
                               absent=json.dumps(list(OMITTED)))
                for j, e in enumerate(group):
                    T = int(e["length"])
                    s0 = start_of.get(int(e["dataset_from_index"]))
                    if s0 is None or s0 + T > len(idx) or idx[s0 + T - 1] != int(e["dataset_from_index"]) + T - 1:
                        raise LeRobotFormatError(f"{where}: episode {e['episode_index']}: rows "
                                                 f"{e['dataset_from_index']}..+{T} are not in the data files")
                    g = f.create_group(f"episode_{j:03d}")
                    var = e.get("variation") or "{}"
                    g.attrs.update(seed=int(e.get("seed", -1) if e.get("seed") is not None else -1),
                                   acting_arm=e["acting_arm"], goal=str(e["tasks"][0]), variation=var, steps=T,
                                   lerobot_episode=int(e["episode_index"]))
                    st, ac, co = state[s0:s0 + T], action[s0:s0 + T], collide[s0:s0 + T]
                    for a_i, a in enumerate(ARMS):
                        _split_columns(g.create_group(f"arms/{a}"), st, STATE_FIELDS, a_i)
                    for a_i, a in enumerate(ARMS):
                        act = g.create_group(f"actions/{a}")
                        _split_columns(act, ac, ACTION_FIELDS, a_i)
                        act.create_dataset("collide", data=co[:, a_i])
                        kf = e.get(f"keyframes.{a}")
                        if kf is None:        # a dataset recorded elsewhere: the demos' own heuristic
                            buf = (HAND_OVER_BUFFER if task == "hand_over_item" else
                                   ACTING_BUFFER if a == e["acting_arm"] else STABILIZING_BUFFER)
                            kf = keyframes(g[f"arms/{a}/gripper_open"][()], g[f"arms/{a}/joint_velocities"][()], buf)
                        g.create_dataset(f"keyframes/{a}", data=np.asarray(kf, dtype=np.int64))
                for c in cams:
                    for j, e in enumerate(group):
                        rgb = video(image_key(c), e)
                        f[f"episode_{j:03d}"].create_dataset(f"cameras/{c}/rgb", data=rgb, chunks=(1, size, size, 3),
                                                             compression="gzip", compression_opts=1, shuffle=True)
        written.append({"path": final, "task": task, "split": split, "episodes": len(group), "skipped": 0})
    if written:
        written[0]["skipped"] = skipped
    return written


def _split_columns(group, columns, fields, arm_index: int) -> None:
    """Writes arm ``arm_index``'s share of the flat ``columns`` (T, sum over both arms of the
    fields' widths; the left arm's fields first) into ``group`` as one dataset per field."""
    k = arm_index * sum(n for _, n in fields)
    for fname, n in fields:
        v = columns[:, k:k + n]
        group.create_dataset(fname, data=v[:, 0] if n == 1 else v)
        k += n
