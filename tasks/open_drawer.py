"""Open Drawer: the stabilizing arm holds the cabinet's top down; the acting arm opens the bottom
drawer. Success: the bottom drawer open by more than OPEN_DISTANCE AND the stabilizing hand in
contact with the cabinet top (opening it without stabilizing is a failure)."""
from __future__ import annotations

import numpy as np

from tasks.base import Task, Variation, down_quat
from tasks.cabinet import Cabinet, sample_cabinet
from tasks.assets import CABINET_APPEARANCES

OPEN_DISTANCE = 0.10   # metres of bottom-drawer travel counted as open
PULL = 0.16


class OpenDrawer(Task):
    name = "open_drawer"
    query = "drawer frame"
    l_as = "open the bottom drawer with the left arm while the right arm holds the cabinet top"
    l_sa = "open the bottom drawer with the right arm while the left arm holds the cabinet top"
    appearances = tuple(CABINET_APPEARANCES)
    drawer = "bottom"

    @classmethod
    def _sample_layout(cls, v: Variation, rng) -> None:
        sample_cabinet(v, rng)

    def build(self) -> None:
        self.cab = Cabinet(self.scene, self.v)

    def object_position(self) -> np.ndarray:
        return self.cab.to_world([0.0, 0.0, self.cab.g.height / 2])

    def object_ids(self) -> dict[str, int]:
        return {"cabinet": self.cab.body}

    def stabilize_point(self) -> np.ndarray:
        """On the top plate, shifted towards the stabilizing arm's side of the cabinet."""
        return self.cab.stabilize_point(self.arm_base(self.stabilizing_arm))

    def expert(self):
        A, S, cab = self.acting_arm, self.stabilizing_arm, self.cab
        n = cab.front_normal
        h = cab.handle(self.drawer)
        qh = self.best_quat(A, h, cab.handle_quats())
        sp = self.stabilize_point()
        qs = down_quat(np.arctan2(n[1], n[0]) + np.pi / 2)
        yield {A: self.pose(h + n * 0.10, qh, True, collide=True), S: self.pose(sp + [0, 0, 0.10], qs, False, collide=True)}
        yield {A: self.pose(h, qh, True), S: self.pose(sp + [0, 0, -0.004], qs, False)}
        yield {A: self.pose(h, qh, False)}
        yield {A: self.pose(h + n * PULL * cab.g.scale, qh, False)}
        p, q = self.scene.grasp_pose(A)
        yield {A: self.pose(p, q, True)}
        yield {A: self.pose(p + n * 0.06 + [0, 0, 0.05], q, True)}

    def success(self) -> bool:
        return self.cab.opening(self.drawer) > OPEN_DISTANCE and self.cab.top_contact(self.scene, self.stabilizing_arm)
