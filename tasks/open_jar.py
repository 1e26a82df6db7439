"""Open Jar: the stabilizing arm grasps the jar; the acting arm unscrews the lid anticlockwise
until it comes off, then lifts it away.

The screw: the lid sits on the jar under a constraint that lets it turn only while a gripper
holds it; each substep the lid's angle follows the acting gripper's turn about the jar's axis,
anticlockwise seen from above increasing it (clockwise screws it back, never past 0), and the
lid rises with the thread's pitch. Only when the jar itself is held by the OTHER gripper does the
lid turn relative to the jar; a free-standing jar simply turns with the lid. After RELEASE_ANGLE
of anticlockwise turning the constraint is removed and the lid can be lifted off.

Success (the paper's): lid released and more than 5 cm from the jar's rim, AND the jar held by the
other gripper with both fingers on it and the gripper's opening between 0.5 and 0.93 of fully open.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.assets import JAR_APPEARANCES, jar_urdf
from tasks.base import Task, Variation, down_quat, gripper_quat, yaw_quat
from tasks.scene import WORKSPACE_CENTRE

PAPER_AREA = (0.43, 0.48)
AREA_SCALE = 0.65          # the part of the paper's area both arms reach (see README.md, 'Spawn areas')
RELEASE_ANGLE = np.deg2rad(120.0)
THREAD_PITCH = 0.004       # metres of rise per full turn
TWIST = np.deg2rad(140.0)
GRIP_RANGE = (0.5, 0.93)


class OpenJar(Task):
    name = "open_jar"
    query = "jar"
    l_as = "unscrew the jar's lid with the left arm while the right arm holds the jar"
    l_sa = "unscrew the jar's lid with the right arm while the left arm holds the jar"
    appearances = tuple(JAR_APPEARANCES)

    @classmethod
    def _sample_layout(cls, v: Variation, rng) -> None:
        """A jar nearer the left arm (y > 0) makes the left arm act (paper appendix)."""
        ax, ay = (a * AREA_SCALE for a in PAPER_AREA)
        x = WORKSPACE_CENTRE[0] + rng.uniform(-ax / 2, ax / 2)
        y = rng.uniform(0.02, ay / 2)
        v.position = (float(x), float(y if v.acting_arm == "left" else -y))
        v.yaw = float(rng.uniform(-np.pi, np.pi))

    def build(self) -> None:
        jar_path, lid_path, self.g = jar_urdf(self.v.scale, self.v.appearance)
        p = np.array([self.v.position[0], self.v.position[1], 0.0])
        self.jar = self.sim.load_urdf(jar_path, p, yaw_quat(self.v.yaw))
        self.lid = self.sim.load_urdf(lid_path, p + [0, 0, self.g.h], yaw_quat(self.v.yaw))
        self.sim.set_dynamics(self.jar, -1, lateralFriction=1.0, spinningFriction=0.01)
        self.angle = 0.0
        # constraint frames are centre-of-mass frames: identity on the jar, the inverse of the
        # lid's pose relative to the jar on the lid (see _set_screw)
        self.screw = self.sim.fixed_constraint(self.jar, self.lid, (0, 0, 0), (0, 0, 0, 1), max_force=2000)
        self._set_screw(0.0)
        self._last_yaw: float | None = None
        self.scene.graspable |= {(self.jar, -1), (self.lid, -1)}
        self.scene.substep_hooks.append(self._screw_hook)

    # ---------------------------------------------------------------- the screw
    def _set_screw(self, angle: float) -> None:
        rel = (0.0, 0.0, self.g.h / 2 + self.g.lid_h / 2 + THREAD_PITCH * angle / (2 * np.pi))
        inv_q = Rotation.from_euler("z", angle).inv()
        self.sim.move_constraint(self.screw, -inv_q.apply(rel), inv_q.as_quat())

    def _gripper_yaw_in_jar(self, arm: str) -> float:
        _, q = self.scene.grasp_pose(arm)
        _, qj = self.sim.get_pose(self.jar)
        R = (Rotation.from_quat(qj).inv() * Rotation.from_quat(q)).as_matrix()
        return float(np.arctan2(R[1, 1], R[0, 1]))   # direction of the closing (y) axis

    def jar_held_by(self, arm: str) -> bool:
        return self.scene.holding(arm) == (self.jar, -1)

    def _screw_hook(self) -> None:
        if self.screw is None:
            return
        holder = next((a for a in ("left", "right") if self.scene.holding(a) == (self.lid, -1)), None)
        if holder is None:
            self._last_yaw = None
            return
        yaw = self._gripper_yaw_in_jar(holder)
        if self._last_yaw is not None:
            d = (yaw - self._last_yaw + np.pi) % (2 * np.pi) - np.pi
            other = "right" if holder == "left" else "left"
            if self.jar_held_by(other):
                self.angle = max(0.0, self.angle + d)
                self._set_screw(self.angle)
            if self.angle >= RELEASE_ANGLE:
                self.sim.detach(self.screw)
                self.screw = None
        self._last_yaw = yaw

    # ---------------------------------------------------------------- task
    def jar_base(self) -> np.ndarray:
        """World position of the jar's bottom centre (its body frame is at the centre of mass)."""
        p, q = self.sim.get_pose(self.jar)
        return p - Rotation.from_quat(q).apply([0, 0, self.g.h / 2])

    def object_position(self) -> np.ndarray:
        return self.sim.get_pose(self.jar)[0]

    def object_ids(self) -> dict[str, int]:
        return {"jar": self.jar, "lid": self.lid}

    def expert(self):
        A, S, g = self.acting_arm, self.stabilizing_arm, self.g
        jp = self.jar_base()
        # stabilizing: a horizontal side grasp at mid height, approaching from the arm's side
        d = jp[:2] - self.arm_base(S)[:2]
        d = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
        closing = np.array([-d[1], d[0], 0.0])
        grasp_s = jp + [0, 0, min(g.h * 0.5, 0.05)]
        qs = self.best_quat(S, grasp_s, [gripper_quat(d, closing), gripper_quat(d, -closing)])
        # acting: top-down on the lid, turned so that the anticlockwise twist stays in joint range
        lid_c = jp + [0, 0, g.h + g.lid_h * 0.5]
        start_yaw = -TWIST / 2 + (np.pi / 2 if A == "left" else -np.pi / 2) * 0.0
        qa0 = self.best_quat(A, lid_c, [down_quat(start_yaw + k * np.pi / 2) for k in range(4)])
        yaw0 = float(np.arctan2(Rotation.from_quat(qa0).as_matrix()[1, 1], Rotation.from_quat(qa0).as_matrix()[0, 1]))
        qa1 = down_quat(yaw0 + TWIST)
        yield {S: self.pose(grasp_s - d * 0.10, qs, True, collide=True),
               A: self.pose(lid_c + [0, 0, 0.12], qa0, True, collide=True)}
        yield {S: self.pose(grasp_s, qs, True)}
        yield {S: self.pose(grasp_s, qs, False), A: self.pose(lid_c, qa0, True)}
        yield {A: self.pose(lid_c, qa0, False)}
        yield {A: self.pose(lid_c + [0, 0, 0.004], qa1, False)}
        away = -np.sign(jp[1] - self.arm_base(A)[1]) * 0.0
        yield {A: self.pose(lid_c + [0, away, 0.15], qa1, False)}

    def success(self) -> bool:
        if self.screw is not None:
            return False
        lp, _ = self.sim.get_pose(self.lid)
        rim = self.jar_base() + [0, 0, self.g.h]
        if np.linalg.norm(lp - rim) < 0.05:
            return False
        S = self.stabilizing_arm
        l, r = self.scene.finger_contacts(S, self.jar)
        held = (l and r) or self.jar_held_by(S)
        return bool(held and GRIP_RANGE[0] <= self.scene.gripper_opening(S) <= GRIP_RANGE[1])
