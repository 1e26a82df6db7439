"""Hand Over Item: the acting arm picks the block up from above and holds it out at the hand-over
point; the stabilizing arm takes it with a side grasp on its lower half; the acting arm lets go.
Success: the block held by the receiving gripper only (the giver touches it no more), above the
table."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.assets import block_urdf
from tasks.base import Task, Variation, down_quat, gripper_quat, yaw_quat
from tasks.scene import WORKSPACE_CENTRE

PAPER_AREA = (0.43, 0.48)
AREA_SCALE = 0.65
BLOCK = (0.045, 0.045, 0.09)
HANDOVER_POINT = np.array([0.0, 0.0, 0.32])   # block centre during the hand-over
LIFTED = 0.10                                  # success: block bottom this high above the table
BLOCK_COLOURS = {"red": "0.85 0.2 0.2 1", "blue": "0.2 0.35 0.85 1", "yellow": "0.9 0.8 0.15 1"}


class HandOverItem(Task):
    name = "hand_over_item"
    query = "cube"
    l_as = "pick up the block with the left arm and hand it over to the right arm"
    l_sa = "pick up the block with the right arm and hand it over to the left arm"
    appearances = tuple(BLOCK_COLOURS)

    @classmethod
    def _sample_layout(cls, v: Variation, rng) -> None:
        ax, ay = (a * AREA_SCALE for a in PAPER_AREA)
        x = WORKSPACE_CENTRE[0] + rng.uniform(-ax / 2, ax / 2)
        y = rng.uniform(0.02, ay / 2)
        v.position = (float(x), float(y if v.acting_arm == "left" else -y))
        v.yaw = float(rng.uniform(-np.pi / 4, np.pi / 4))

    @property
    def size(self) -> np.ndarray:
        """The block's size at this episode's scale (the paper's 90-100% variation)."""
        return np.asarray(BLOCK) * self.v.scale

    def build(self) -> None:
        size = self.size
        self.block = self.sim.load_urdf(block_urdf(tuple(size), BLOCK_COLOURS[self.v.appearance]),
                                        (self.v.position[0], self.v.position[1], size[2] / 2 + 0.001),
                                        yaw_quat(self.v.yaw))
        self.sim.set_dynamics(self.block, -1, lateralFriction=1.0)
        self.scene.graspable.add((self.block, -1))

    def object_position(self) -> np.ndarray:
        return self.sim.get_pose(self.block)[0]

    def object_ids(self) -> dict[str, int]:
        return {"block": self.block}

    def expert(self):
        A, S = self.acting_arm, self.stabilizing_arm
        bp, bq = self.sim.get_pose(self.block)
        yaw = Rotation.from_quat(bq).as_euler("xyz")[2]
        H = self.size[2]
        top = bp + [0, 0, H / 2 - 0.02]
        qa = self.best_quat(A, top, [down_quat(yaw), down_quat(yaw + np.pi / 2), down_quat(yaw + np.pi),
                                     down_quat(yaw - np.pi / 2)])
        side = 1.0 if S == "left" else -1.0            # the receiver stands at +y (left) or -y (right)
        approach = np.array([0.0, -side, 0.0])         # the receiver reaches towards the centre
        low = HANDOVER_POINT - [0, 0, H / 2 - 0.022]
        qs = self.best_quat(S, low, [gripper_quat(approach, (1, 0, 0)), gripper_quat(approach, (-1, 0, 0))])
        hand_top = HANDOVER_POINT + [0, 0, H / 2 - 0.02]
        qa_h = self.best_quat(A, hand_top, [down_quat(np.pi / 2), down_quat(-np.pi / 2)])
        yield {A: self.pose(top + [0, 0, 0.10], qa, True, collide=True),
               S: self.pose(low - approach * 0.16, qs, True, collide=True)}
        yield {A: self.pose(top, qa, True)}
        yield {A: self.pose(top, qa, False)}
        yield {A: self.pose(top + [0, 0, 0.12], qa, False)}
        yield {A: self.pose(hand_top, qa_h, False)}
        yield {S: self.pose(low, qs, True)}
        yield {S: self.pose(low, qs, False)}
        yield {A: self.pose(hand_top, qa_h, True)}
        yield {A: self.pose(hand_top + [0, 0, 0.10], qa_h, True)}

    def success(self) -> bool:
        S, A = self.stabilizing_arm, self.acting_arm
        bp, _ = self.sim.get_pose(self.block)
        l, r = self.scene.finger_contacts(S, self.block)
        held = (l and r) or self.scene.holding(S) == (self.block, -1)
        giver_free = self.scene.holding(A) is None and not self.scene.touching(A, self.block)
        return bool(held and giver_free and bp[2] - self.size[2] / 2 > LIFTED)
