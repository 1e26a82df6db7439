"""Put Item in Drawer: the acting arm (the one the cabinet faces) opens the top drawer; the other
arm picks the item up from the cabinet's top and places it in the open drawer.
Success: the item's centre inside the top drawer's inner volume."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.assets import CABINET_APPEARANCES, block_urdf
from tasks.base import Task, Variation, down_quat
from tasks.cabinet import DRAWERS, Cabinet, sample_cabinet

ITEM = (0.04, 0.04, 0.04)
PULL = 0.18


class PutItemInDrawer(Task):
    name = "put_item_in_drawer"
    query = "drawer frame"
    l_as = "open the top drawer with the left arm and put the item in it with the right arm"
    l_sa = "open the top drawer with the right arm and put the item in it with the left arm"
    appearances = tuple(CABINET_APPEARANCES)
    drawer = "top"
    max_control_steps = 700

    @classmethod
    def _sample_layout(cls, v: Variation, rng) -> None:
        sample_cabinet(v, rng)

    def build(self) -> None:
        self.cab = Cabinet(self.scene, self.v)
        S_base = self.arm_base("right" if self.v.acting_arm == "left" else "left")
        g = self.cab.g
        side = np.sign(self.cab.rot.inv().apply(S_base - self.cab.origin)[1]) or 1.0
        p = self.cab.to_world([g.s(0.09), side * g.s(0.10), g.height + ITEM[2] / 2 + 0.001])
        self.item = self.sim.load_urdf(block_urdf(ITEM, "0.2 0.7 0.3 1", name="item", mass=0.05), p,
                                       Rotation.from_euler("z", self.cab.yaw).as_quat())
        self.sim.set_dynamics(self.item, -1, lateralFriction=1.0)
        self.scene.graspable.add((self.item, -1))

    def object_position(self) -> np.ndarray:
        return self.cab.to_world([0.0, 0.0, self.cab.g.height / 2])

    def object_ids(self) -> dict[str, int]:
        return {"cabinet": self.cab.body, "item": self.item}

    def item_in_drawer_local(self) -> np.ndarray:
        """The item's centre in the top drawer's frame (the cabinet frame moved by the opening)."""
        p, _ = self.sim.get_pose(self.item)
        local = self.cab.rot.inv().apply(p - self.cab.origin)
        local[0] -= self.cab.opening(self.drawer)
        return local

    def expert(self):
        A, S, cab = self.acting_arm, self.stabilizing_arm, self.cab
        n = cab.front_normal
        h = cab.handle(self.drawer)
        qh = self.best_quat(A, h, cab.handle_quats())
        ip, _ = self.sim.get_pose(self.item)
        yaw_n = np.arctan2(n[1], n[0])
        qi = self.best_quat(S, ip, [down_quat(yaw_n + k * np.pi / 2) for k in range(4)])
        yield {A: self.pose(h + n * 0.10, qh, True, collide=True), S: self.pose(ip + [0, 0, 0.10], qi, True, collide=True)}
        yield {A: self.pose(h, qh, True), S: self.pose(ip, qi, True)}
        yield {A: self.pose(h, qh, False), S: self.pose(ip, qi, False)}
        yield {A: self.pose(h + n * PULL * cab.g.scale, qh, False), S: self.pose(ip + [0, 0, 0.12], qi, False)}
        p, q = self.scene.grasp_pose(A)
        yield {A: self.pose(p, q, True)}
        yield {A: self.pose(p + n * 0.08 + [0, 0, -0.02], q, True)}
        # the drawer's inside, in front of the carcass: local x just past the front face
        g = cab.g
        lo, hi = g.drawer_interior_local(DRAWERS[self.drawer])
        opening = cab.opening(self.drawer)
        target = cab.to_world([min(hi[0] + opening - 0.035, g.s(g.depth / 2) + 0.05), 0.0, lo[2] + ITEM[2] / 2 + 0.015])
        sp, sq = self.scene.grasp_pose(S)
        yield {S: self.pose(target + [0, 0, 0.12], sq, False)}
        yield {S: self.pose(target, sq, False)}
        yield {S: self.pose(target, sq, True)}
        yield {S: self.pose(target + [0, 0, 0.12], sq, True)}

    def success(self) -> bool:
        lo, hi = self.cab.g.drawer_interior_local(DRAWERS[self.drawer])
        local = self.item_in_drawer_local()
        inside = all(lo[i] - 0.005 <= local[i] <= hi[i] + 0.005 for i in range(3))
        free = all(self.scene.holding(a) != (self.item, -1) for a in ("left", "right"))
        return bool(inside and free)
