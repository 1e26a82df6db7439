"""PyBullet backend: a DIRECT client (no GUI), 240 Hz physics, the CPU tiny renderer; and the
kinematics model the arms solve IK with (PyBullet's damped least squares on a private client)."""
from __future__ import annotations

import numpy as np

from tasks.sim._quiet import import_pybullet
from tasks.sim.base import Contact, KinematicsModel, RenderResult, Sim

pb = import_pybullet()      # its build-time banner to stderr, not stdout


def _contact(c) -> Contact:
    # getContactPoints / getClosestPoints tuples: (flag, bodyA, bodyB, linkA, linkB, posA, posB,
    # normal, distance, normalForce, ...)
    return Contact(body_a=c[1], link_a=c[3], body_b=c[2], link_b=c[4], distance=float(c[8]),
                   normal_force=float(c[9]))


class PyBulletSim(Sim):
    name = "pybullet"

    def __init__(self, physics_hz: int = 240, solver_iterations: int = 50):
        self.physics_hz = physics_hz
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(1.0 / physics_hz, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=solver_iterations, physicsClientId=c)
        self._query_boxes: dict[tuple, int] = {}     # half extents -> collision shape (box_overlaps)

    # ----------------------------------------------------------------------------- bodies
    def load_urdf(self, path, position, orientation=(0, 0, 0, 1), fixed=False, scale=1.0) -> int:
        flags = pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS | pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        return pb.loadURDF(path, list(position), list(orientation), useFixedBase=fixed,
                           globalScaling=scale, flags=flags, physicsClientId=self.client)

    def remove(self, body: int) -> None:
        pb.removeBody(body, physicsClientId=self.client)

    def bodies(self) -> list[int]:
        c = self.client
        return [pb.getBodyUniqueId(i, physicsClientId=c) for i in range(pb.getNumBodies(physicsClientId=c))]

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)

    def get_pose(self, body, link=-1):
        if link == -1:
            p, q = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        else:
            s = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.client)
            p, q = s[4], s[5]
        return np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)

    def com_pose(self, body, link=-1):
        """Pose of the link's centre-of-mass frame (the frame constraints are expressed in)."""
        if link == -1:
            return self.get_pose(body, -1)
        s = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return np.asarray(s[0], dtype=np.float64), np.asarray(s[1], dtype=np.float64)

    def set_pose(self, body, position, orientation) -> None:
        pb.resetBasePositionAndOrientation(body, list(position), list(orientation), physicsClientId=self.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def num_joints(self, body) -> int:
        return pb.getNumJoints(body, physicsClientId=self.client)

    def joint_info(self, body, j):
        return pb.getJointInfo(body, j, physicsClientId=self.client)

    def joint_states(self, body, joints):
        states = pb.getJointStates(body, list(joints), physicsClientId=self.client)
        return (np.array([s[0] for s in states], dtype=np.float64),
                np.array([s[1] for s in states], dtype=np.float64))

    def reset_joints(self, body, joints, positions) -> None:
        for j, q in zip(joints, positions):
            pb.resetJointState(body, j, float(q), 0.0, physicsClientId=self.client)

    def position_control(self, body, joints, targets, forces, gains=None) -> None:
        kw = {}
        if gains is not None:
            kw["positionGains"] = list(gains)
        pb.setJointMotorControlArray(body, list(joints), pb.POSITION_CONTROL, targetPositions=list(targets),
                                     forces=list(forces), physicsClientId=self.client, **kw)

    def free_joint(self, body, joint, friction_force: float = 0.0) -> None:
        pb.setJointMotorControl2(body, joint, pb.VELOCITY_CONTROL, targetVelocity=0, force=friction_force,
                                 physicsClientId=self.client)

    def aabb(self, body, link=None) -> tuple[np.ndarray, np.ndarray]:
        links = range(-1, self.num_joints(body)) if link is None else [link]
        boxes = [pb.getAABB(body, j, physicsClientId=self.client) for j in links]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def set_colour(self, body, link, rgba) -> None:
        pb.changeVisualShape(body, link, rgbaColor=list(rgba), physicsClientId=self.client)

    def set_friction(self, body, link, lateral, spinning=None) -> None:
        kw = {} if spinning is None else {"spinningFriction": spinning}
        pb.changeDynamics(body, link, lateralFriction=lateral, physicsClientId=self.client, **kw)

    # ----------------------------------------------------------------------------- contacts
    def contacts(self, body_a, body_b=None, link_a=None) -> list:
        kw = {"bodyA": body_a}
        if body_b is not None:
            kw["bodyB"] = body_b
        if link_a is not None:
            kw["linkIndexA"] = link_a
        return [_contact(c) for c in pb.getContactPoints(physicsClientId=self.client, **kw)]

    def closest(self, body_a, body_b, distance, link_a=None, link_b=None) -> list:
        kw = {}
        if link_a is not None:
            kw["linkIndexA"] = link_a
        if link_b is not None:
            kw["linkIndexB"] = link_b
        return [_contact(c) for c in pb.getClosestPoints(body_a, body_b, distance, physicsClientId=self.client, **kw)]

    def box_overlaps(self, body, link, position, orientation, half_extents) -> bool:
        """``getClosestPoints`` between a free box collision shape (no body: it is in nobody's
        way) and the link: a pair at negative distance penetrates the box."""
        key = tuple(round(float(h), 6) for h in half_extents)
        if key not in self._query_boxes:
            self._query_boxes[key] = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(key), physicsClientId=self.client)
        found = pb.getClosestPoints(bodyA=-1, bodyB=body, distance=0.0, linkIndexB=link,
                                    collisionShapeA=self._query_boxes[key],
                                    collisionShapePositionA=list(map(float, position)),
                                    collisionShapeOrientationA=list(map(float, orientation)), physicsClientId=self.client)
        return any(c[8] < 0.0 for c in found)

    def collision_detection(self) -> None:
        pb.performCollisionDetection(physicsClientId=self.client)

    def save_state(self) -> int:
        return pb.saveState(physicsClientId=self.client)

    def restore_state(self, state: int) -> None:
        pb.restoreState(stateId=state, physicsClientId=self.client)

    def remove_state(self, state: int) -> None:
        pb.removeState(state, physicsClientId=self.client)

    # ----------------------------------------------------------------------------- constraints
    def attach(self, parent, parent_link, child, child_link=-1, max_force=500.0) -> int:
        """Fix ``child`` to ``parent`` in their current relative pose (RLBench-style grasp)."""
        pp, pq = self.com_pose(parent, parent_link)
        cp, cq = self.com_pose(child, child_link)
        inv_p, inv_q = pb.invertTransform(pp.tolist(), pq.tolist())
        rel_p, rel_q = pb.multiplyTransforms(inv_p, inv_q, cp.tolist(), cq.tolist())
        cid = pb.createConstraint(parent, parent_link, child, child_link, pb.JOINT_FIXED, [0, 0, 0],
                                  parentFramePosition=rel_p, childFramePosition=[0, 0, 0],
                                  parentFrameOrientation=rel_q, childFrameOrientation=[0, 0, 0, 1],
                                  physicsClientId=self.client)
        pb.changeConstraint(cid, maxForce=max_force, physicsClientId=self.client)
        return cid

    def fixed_constraint(self, parent, child, rel_position, rel_orientation, max_force=500.0) -> int:
        cid = pb.createConstraint(parent, -1, child, -1, pb.JOINT_FIXED, [0, 0, 0],
                                  parentFramePosition=list(rel_position), childFramePosition=[0, 0, 0],
                                  parentFrameOrientation=list(rel_orientation), physicsClientId=self.client)
        pb.changeConstraint(cid, maxForce=max_force, physicsClientId=self.client)
        return cid

    def move_constraint(self, cid, rel_position, rel_orientation, max_force=None) -> None:
        kw = {} if max_force is None else {"maxForce": max_force}
        pb.changeConstraint(cid, jointChildPivot=list(rel_position), jointChildFrameOrientation=list(rel_orientation),
                            physicsClientId=self.client, **kw)

    def couple_joints(self, body, joint_a, joint_b, ratio: float = -1.0, max_force: float = 50.0) -> int:
        """A gear constraint between two joints of one body (the Panda's mimicking fingers, as in
        pybullet_robots' panda_sim)."""
        cid = pb.createConstraint(body, joint_a, body, joint_b, jointType=pb.JOINT_GEAR, jointAxis=[1, 0, 0],
                                  parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0],
                                  physicsClientId=self.client)
        pb.changeConstraint(cid, gearRatio=ratio, erp=0.1, maxForce=max_force, physicsClientId=self.client)
        return cid

    def detach(self, constraint) -> None:
        pb.removeConstraint(constraint, physicsClientId=self.client)

    # ----------------------------------------------------------------------------- rendering
    def render(self, width, height, intrinsics, extrinsics, near, far) -> RenderResult:
        view = view_matrix(extrinsics)
        proj = projection_matrix(intrinsics, width, height, near, far)
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            width, height, viewMatrix=view.T.reshape(-1).tolist(), projectionMatrix=proj.T.reshape(-1).tolist(),
            renderer=pb.ER_TINY_RENDERER, physicsClientId=self.client)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(height, width)
        depth = (far * near / (far - (far - near) * zbuf)).astype(np.float32)
        seg = np.asarray(seg, dtype=np.int32).reshape(height, width)
        seg = np.where(seg < 0, -1, seg & ((1 << 24) - 1)).astype(np.int32)
        return RenderResult(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth, seg=seg)


def view_matrix(extrinsics: np.ndarray) -> np.ndarray:
    """OpenGL world-to-camera matrix from camera-to-world extrinsics in OpenCV axes."""
    R, t = np.asarray(extrinsics)[:3, :3], np.asarray(extrinsics)[:3, 3]
    gl = R * np.array([1.0, -1.0, -1.0])        # OpenGL's camera looks down -z with y up
    view = np.eye(4)
    view[:3, :3] = gl.T
    view[:3, 3] = -gl.T @ t
    return view


def projection_matrix(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """PyBullet's perspective projection for the vertical field of view of ``K`` (square pixels).
    The tiny renderer puts the optical axis at column W/2 and row H/2 - 1 (measured: a sphere on
    the axis renders centred there); ``tasks.scene.intrinsics`` says so in K."""
    fov = 2.0 * np.degrees(np.arctan((height / 2.0) / float(K[1, 1])))
    return np.asarray(pb.computeProjectionMatrixFOV(fov, width / height, near, far)).reshape(4, 4).T


class PyBulletKinematics(KinematicsModel):
    """The Panda on its own DIRECT client (so solving never disturbs a simulation), with the table
    top as a box for clearance queries."""

    def __init__(self, urdf: str, base_position, base_orientation):
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        self.robot = pb.loadURDF(urdf, list(base_position), list(base_orientation), useFixedBase=True,
                                 physicsClientId=c)
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[2.0, 2.0, 0.05], physicsClientId=c)
        self.table = pb.createMultiBody(0, box, basePosition=[0, 0, -0.05], physicsClientId=c)
        self.n_movable = sum(pb.getJointInfo(self.robot, j, physicsClientId=c)[2] != pb.JOINT_FIXED
                             for j in range(pb.getNumJoints(self.robot, physicsClientId=c)))

    def alive(self) -> bool:
        return self.client is not None and pb.isConnected(self.client)

    def close(self) -> None:
        if self.alive():
            pb.disconnect(self.client)
        self.client = None

    def _set(self, q) -> None:
        for j, v in enumerate(q):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)

    def fk(self, q, link):
        self._set(q)
        s = pb.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
        return np.asarray(s[4]), np.asarray(s[5])

    def solve(self, link, position, quaternion, seed, rest, lower, upper):
        self._set(seed)
        lower, upper, rest = list(lower), list(upper), list(rest)
        pad = self.n_movable - len(lower)          # the fingers: their joints stay where they are
        lower, upper, rest = lower + [0.0] * pad, upper + [0.04] * pad, rest + [0.02] * pad
        sol = pb.calculateInverseKinematics(
            self.robot, link, list(position), list(quaternion), lowerLimits=lower, upperLimits=upper,
            jointRanges=[u - l for u, l in zip(upper, lower)], restPoses=rest, maxNumIterations=100,
            residualThreshold=1e-5, physicsClientId=self.client)
        return np.asarray(sol[:len(seed)])

    def raw_ik(self, link, position) -> None:
        """One unverified position-only solve (``harness bench``'s reference row)."""
        pb.calculateInverseKinematics(self.robot, link, list(position), physicsClientId=self.client)

    def table_distance(self, q, links, up_to):
        self._set(q)
        d = up_to
        for j in links:
            for c in pb.getClosestPoints(self.robot, self.table, up_to, linkIndexA=j, physicsClientId=self.client):
                d = min(d, c[8])
        return d
