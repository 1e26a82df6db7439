"""Held-out keyframe errors of a trained voxel policy: what it predicts for each keyframe sample
of some demos (no augmentation), against the expert's target.

Per sample: the distance from the predicted next-best voxel's centre to the expert's position, the
rotation error (after the mirror-grasp canonicalisation the targets use), and whether the gripper
open and collide flags match. Rollout success hides which of these fails; this does not.

    python -m harness keyframe-error --method voxact_b --policy acting --checkpoint A.safetensors DEMOS.h5 [...]
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation


@dataclass
class KeyframeErrors:
    policy: str
    samples: int
    translation_cm: np.ndarray     # (N,) distance of the predicted voxel centre to the target
    rotation_deg: np.ndarray       # (N,)
    open_correct: np.ndarray       # (N,) bool
    collide_correct: np.ndarray    # (N,) bool
    keyframe: np.ndarray           # (N,) int, the keyframe index j of each sample's target

    def per_keyframe(self) -> list[dict]:
        """The same figures per keyframe index j (which phase of the task fails: the pre-grasp,
        the grasp, the pull ...)."""
        out = []
        for j in np.unique(self.keyframe):
            m = self.keyframe == j
            t = self.translation_cm[m]
            out.append({"keyframe": int(j), "samples": int(m.sum()), "translation_cm_mean": float(t.mean()),
                        "within_2cm": float((t < 2.0).mean()),
                        "rotation_deg_median": float(np.median(self.rotation_deg[m])),
                        "open_accuracy": float(self.open_correct[m].mean()),
                        "collide_accuracy": float(self.collide_correct[m].mean())})
        return out

    def summary(self) -> dict:
        t = self.translation_cm
        return {"policy": self.policy, "samples": self.samples, "per_keyframe": self.per_keyframe(),
                "translation_cm_mean": float(t.mean()), "translation_cm_median": float(np.median(t)),
                "within_1cm": float((t < 1.0).mean()), "within_2cm": float((t < 2.0).mean()),
                "rotation_deg_median": float(np.median(self.rotation_deg)),
                "open_accuracy": float(self.open_correct.mean()),
                "collide_accuracy": float(self.collide_correct.mean())}


@torch.no_grad()
def keyframe_errors(runner, policy: str, demo_paths: list[str], batch: int = 8,
                    progress: bool = False) -> KeyframeErrors:
    """``runner`` is a loaded voxel-policy runner (VoxAct-B, its ablations, Bimanual PerActs).
    ``progress`` shows bars on stderr for building the samples and for scoring them."""
    import sys

    from tqdm import tqdm

    from methods.voxact_b.data import KeyframeDataset, canonical_grasp
    from methods.voxact_b.runner import decode_keyframe
    cfg = runner.config
    model = runner.models[policy]
    data = KeyframeDataset(demo_paths, policy, cfg, progress=progress)
    trans, rot, op, col = [], [], [], []
    steps = [s.step for s in data.samples]
    for i in tqdm(range(0, len(data), batch), desc=f"score {policy}", unit="batch", disable=not progress,
                  file=sys.stderr, leave=False):
        idx = list(range(i, min(len(data), i + batch)))
        b = data.batch(idx, None, cfg.device)
        out = model(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
        for j in range(len(idx)):
            a = decode_keyframe(out, j, b["bounds"][j], cfg)
            trans.append(100 * float(np.linalg.norm(a.position - b["poses"][j][:3])))
            target = Rotation.from_quat(canonical_grasp(b["poses"][j][3:]))
            rot.append(float(np.degrees((Rotation.from_quat(a.quaternion).inv() * target).magnitude())))
            op.append(int(a.gripper_open) == int(b["target"]["open"][j]))
            col.append(int(a.collide) == int(b["target"]["collide"][j]))
    return KeyframeErrors(policy, len(data), np.array(trans), np.array(rot), np.array(op), np.array(col),
                          np.array(steps))
