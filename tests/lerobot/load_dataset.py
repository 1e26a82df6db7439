"""Run in the lerobot-dataset venv (make lerobot-venv), not in the project's: loads a dataset
with lerobot-dataset's own ``LeRobotDataset`` and dumps what it returns for the test to compare
with the demo files (tests/test_lerobot.py).

    .venv-lerobot/bin/python tests/lerobot/load_dataset.py DATASET_DIR OUT_PREFIX

writes OUT_PREFIX.npz (every frame, in index order: each camera's decoded image as uint8 H x W x 3,
observation.state, action, action.collide, timestamp, frame_index, episode_index, index,
task_index; and one delta-timestamps query: the action chunk of frame ``CHUNK_AT``) and
OUT_PREFIX.json (the metadata: info, the episodes table, the tasks, the stats' keys, each frame's
task string, versions)."""
import importlib.metadata
import importlib.util
import json
import os
import sys

if importlib.util.find_spec("torchvision") is None:
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "torchvision_standin"))

import numpy as np  # noqa: E402
from ledataset.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

CHUNK = 10          # an ACT-style action chunk: the next 10 control steps
CHUNK_AT = 3


def main(root: str, out: str) -> None:
    ds = LeRobotDataset("voxactb/roundtrip", root=root, video_backend="torchcodec")
    cams = ds.meta.video_keys
    arrays: dict[str, list] = {k: [] for k in (*cams, "observation.state", "action", "action.collide", "timestamp",
                                               "frame_index", "episode_index", "index", "task_index")}
    tasks = []
    for i in range(len(ds)):
        item = ds[i]
        for k in arrays:
            v = item[k].numpy()
            if k in cams:           # (3, H, W) float in [0, 1] -> (H, W, 3) uint8
                v = np.clip(np.rint(v.transpose(1, 2, 0) * 255.0), 0, 255).astype(np.uint8)
            arrays[k].append(v)
        tasks.append(item["task"])
    dump = {k.replace("/", "|"): np.stack(v) for k, v in arrays.items()}
    fps = ds.fps
    chunked = LeRobotDataset("voxactb/roundtrip", root=root, video_backend="torchcodec",
                             delta_timestamps={"action": [t / fps for t in range(CHUNK)]})
    c = chunked[CHUNK_AT]
    dump["chunk.action"] = c["action"].numpy()
    dump["chunk.action_is_pad"] = c["action_is_pad"].numpy()
    np.savez(out + ".npz", **dump)
    episodes = [dict(ds.meta.episodes[i]) for i in range(ds.meta.total_episodes)]
    meta = {"info": ds.meta.info, "episodes": episodes, "tasks": {str(k): int(v) for k, v in
                                                                   ds.meta.tasks["task_index"].items()},
            "stats": {k: sorted(v) for k, v in (ds.meta.stats or {}).items()}, "frame_tasks": tasks,
            "num_frames": ds.num_frames, "num_episodes": ds.num_episodes, "fps": fps, "video_keys": cams,
            "camera_keys": ds.meta.camera_keys, "video_backend": ds.video_backend,
            "versions": {p: importlib.metadata.version(p) for p in ("lerobot-dataset", "torchcodec", "datasets")}}
    with open(out + ".json", "w") as f:
        json.dump(meta, f, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
