"""The detection page: the learned detector beside the renderer's mask on unseen test episodes.

``python -m reports.detection results/detection-cpu`` reads what the folder holds, written by
``harness detector train ... --json`` (``<task>.train.json``) and ``harness bench detection ...
--json`` (``<task>.<detector>.json``; ``<task>.<detector>@<appearance>.json`` on scenes of another
appearance, e.g. ``@random``: the new appearances), and rewrites the folder's ``README.md`` between the
markers ``<!-- detection table -->`` and ``<!-- /detection table -->`` (the text around them is
hand-written). Nothing is measured here.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["table", "write"]

BEGIN, END = "<!-- detection table -->", "<!-- /detection table -->"
TASKS = ("open_drawer", "put_item_in_drawer", "open_jar", "hand_over_item")


def _load(folder: Path, name: str) -> dict | None:
    p = folder / name
    return json.loads(p.read_text()) if p.is_file() else None


def table(folder: str | Path) -> str:
    folder = Path(folder)
    rows = ["| task | detector | trained on | test scenes | centroid error, mean / max | undetected | front-mask IoU, "
            "mean (min) | roles | yaw error | auto-alpha, mean (min..max) |", "|---|---|---|---|---|---|---|---|---|---|"]
    commands = []
    for task in TASKS:
        names = [p.name[len(task) + 1:-5] for p in folder.glob(f"{task}.*.json")
                 if not p.name[len(task) + 1:].startswith("train")]
        # by appearance (the training scenes' first), then sim_mask before the learned ones
        names.sort(key=lambda n: ("@" in n, n.partition("@")[2], n.partition("@")[0] != "sim_mask", n.partition("@")[0]))
        for name in names:
            det, _, app = name.partition("@")
            b = _load(folder, f"{task}.{name}.json")
            train = _load(folder, f"{task}.train{det[len('learned'):]}.json") if det.startswith("learned") else None
            if train:
                trained = (f"{train['images']} images ({train['episodes']} training episodes, {train['frames']} frames x "
                           f"{len(train['cameras'])} cameras), {train['spec']['steps']} steps"
                           + (", full resolution" if train["spec"].get("factor", 2) == 1 else "")
                           + (f", {train['spec']['appearance']} appearance" if train["spec"].get("appearance") else ""))
            else:
                trained = "- (the renderer's instance mask)"
            aa = b["auto_alpha"]
            found = b.get("undetected", 0) < b["seeds"]
            yaw = f"{b['yaw_error_deg_mean']:.1f} deg" if b.get("yaw_error_deg_mean") is not None else "-"
            alpha = f"{aa['mean']:.3f} ({aa['min']:.3f}..{aa['max']:.3f})" if found else "-"
            err = f"{b['centroid_error_cm_mean']:.2f} / {b['centroid_error_cm_max']:.2f} cm" if found else "-"
            apps = b.get("appearances") or {}
            scenes = ("the training scenes' appearance" if not b.get("appearance") else
                      f"{b['appearance']}: " + ", ".join(f"{a} {n}" for a, n in apps.items()) if apps else b["appearance"])
            rows.append(f"| {task} | `{b['detector']}` | {trained} | {scenes} | {err} | {b.get('undetected', 0)}/{b['seeds']} | "
                        f"{b['mask_iou_mean']:.3f} ({b['mask_iou_min']:.3f}) | {b['roles_agree']}/{b['seeds']} | {yaw} | "
                        f"{alpha} |")
            commands.append(f"    {b['command']} --json")
            if train and not app:                   # the same detector's training, listed once
                commands.append(f"    python -m harness detector train --task {task} --episodes {train['episodes']} "
                                f"--steps {train['spec']['steps']}"
                                + (f" --factor {train['spec']['factor']}" if train["spec"].get("factor", 2) != 2 else "")
                                + (f" --appearance {train['spec']['appearance']}" if train["spec"].get("appearance") else "")
                                + f" --out DIR --json   # {train['render_s']:.0f} s rendering, "
                                f"{train['train_s']:.0f} s training, final loss {train['final_loss']:.4f}")
    return "\n".join(rows) + "\n\nCommands (DIR: the detector's folder; the JSON files here are their outputs):\n\n" + \
        "\n".join(commands) + "\n"


def write(folder: str | Path) -> Path:
    page = Path(folder) / "README.md"
    text = page.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"error: {page} has no {BEGIN} ... {END} markers")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    page.write_text(head + BEGIN + "\n" + table(folder) + END + tail)
    return page


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python -m reports.detection FOLDER")
    print(write(sys.argv[1]))
