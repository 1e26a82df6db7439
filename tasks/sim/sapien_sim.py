"""SAPIEN 3 backend: PhysX 5 on the CPU (``PhysxCpuSystem``), 240 Hz, and SAPIEN's Vulkan
renderer (a GPU, or Mesa's lavapipe >= 25 on the CPU).

It keeps the conventions of ``tasks.sim.base`` exactly as the PyBullet backend has them, so the
task code runs unchanged on either:

- Bodies are integer ids handed out in load order. A URDF with joints becomes a
  ``PhysxArticulation`` (SAPIEN's URDF loader; fixed joints are kept as links), a single-link URDF
  a rigid actor (static when ``fixed``). Link ``i`` is the child link of the URDF's ``i``-th joint
  (matched by joint name, so SAPIEN's own traversal order does not matter); ``-1`` the root.
- Poses: a link's pose is its URDF frame; the base (``-1``) is reported, set and constrained in
  its centre-of-mass frame (the URDF's ``<inertial><origin>``), as PyBullet's
  ``getBasePositionAndOrientation`` does (``tasks.open_jar`` relies on it). Constraint frames are
  centre-of-mass frames on both sides, as PyBullet's ``createConstraint`` has them.
- Position control: a PhysX joint drive in force mode whose damping ``D`` and stiffness
  ``K = D * gain * physics_hz`` make the velocity servo PyBullet's position motor is
  (``gain`` is PyBullet's ``positionGain``, 0.1 by default), with ``force_limit`` the motor's force.
  Links of fixed-base articulations carry no gravity (the arms are gravity compensated, as a real
  Panda's controller does); a joint drive would otherwise sag by torque / stiffness.
- ``free_joint``: a zero-velocity drive whose force limit is the friction force (PyBullet's
  velocity motor with a maximum force; the drawers' slides).
- ``couple_joints``: a PhysX fixed tendon ``ratio * q_a + q_b = 0`` (PyBullet's gear constraint).
  SAPIEN's URDF loader already builds one for a ``<mimic>`` joint (the Panda's second finger);
  that one is reused.
- Friction: a ``PhysxMaterial`` (static = dynamic = the lateral coefficient) on the link's
  shapes; PhysX combines two materials by averaging (PyBullet multiplies). "Spinning" friction
  maps to the shapes' torsional patch radius.
- Attachments (``attach``): a ``PhysxDriveComponent`` (a D6 joint) with its three linear axes
  locked and a stiff slerp drive (torque-limited by ``max_force``) holding the orientation.
  ``fixed_constraint`` (the lid's seat on the jar) is the same joint held by compliant linear and
  slerp drives (see FIXED_STIFFNESS);
  ``move_constraint`` moves the joint's frame on the child.
- ``contacts``: the contact points PhysX reported for the last physics step
  (``PhysxCpuSystem.get_contacts``), separation as ``distance``, impulse / dt as the normal force.
- ``closest`` / ``collision_detection``: SAPIEN 3 has no distance query (only ``raycast``), so the
  backend probes PhysX's own narrow phase: it packs the world state (``PhysxCpuSystem.pack``), runs
  one step, reads the contact points, and unpacks the state again. PhysX reports every shape pair
  closer than the sum of the two shapes' contact offsets (CONTACT_OFFSET each) with its signed
  separation, so pairs up to 2 * CONTACT_OFFSET apart are found; a larger query distance raises
  the two bodies' offsets for the probe. The probe is cached until the next change of state.
- ``box_overlaps`` (the gripper's attach sensor): the same probe with a box actor added for its
  one step and removed after the unpack.
- ``save_state`` / ``restore_state``: ``PhysxCpuSystem.pack`` / ``unpack`` (every rigid body's
  pose and velocity, every articulation's root pose, velocity, joint positions and velocities).
- Rendering: a ``RenderCameraComponent`` per image size whose ``set_perspective_parameters`` take
  K (shifted by half a pixel: SAPIEN's pixel centres are at +0.5, ``tasks.sim.base``'s at integer
  indices); the pose comes from the OpenCV extrinsics; depth is -z of SAPIEN's camera-space
  ``Position`` picture (``far`` where nothing is hit); segmentation maps the per-entity ids of the
  ``Segmentation`` picture to body ids. When no Vulkan device can be had the simulation still
  runs, without render bodies, and ``render`` raises ``RendererUnavailable``.
- IK/FK are not this backend's: ``tasks.robot.Kinematics`` uses the same kinematic model on every
  backend (``tasks.sim.KINEMATICS``), so a seed draws the same layouts and plans on each.

The file is longer than ~500 lines because it is one class: ``SapienSim`` implements every method
of ``tasks.sim.base.Sim`` over state they all share (the body table, the probe cache, the
constraint table, the cameras), and its helpers above it read the URDFs it loads. Split by
method group, each part would reach into the others' state; the notes above are its map.
"""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tasks.sim.base import Contact, RendererUnavailable, RenderResult, Sim

import sapien  # noqa: E402  (after the interface: a missing sapien fails here, clearly)

CONTACT_OFFSET = 0.01        # m per shape: pairs within 2 * CONTACT_OFFSET are reported by PhysX
DEFAULT_FRICTION = 0.5       # PyBullet's default lateral friction
ARM_DAMPING = 400.0          # N m s / rad of a position drive (K = D * gain * physics_hz)
FINGER_DAMPING = 500.0       # N s / m of a prismatic position drive
FREE_DAMPING = 1.0e4         # the free joint's zero-velocity drive (force-limited: dry friction)
DEFAULT_GAIN = 0.1           # PyBullet's default positionGain
TENDON_STIFFNESS = 1.0e5
ATTACH_STIFFNESS = 1.0e6     # slerp drive of attachments (N m / rad), torque-limited by max_force
ATTACH_DAMPING = 1.0e3
# fixed_constraint (the lid's seat on the jar, until a gripper grasps the lid): compliant
# springs, as PyBullet's constraint solver holds it softly (its ERP). The stiffnesses were chosen
# when the constraint was a screw the gripper turned (~0.5 N m for a substep's turn, ~2.5 N for
# the thread's rise); the seat needs no more than that.
FIXED_STIFFNESS = 100.0       # N m / rad
FIXED_DAMPING = 0.5
FIXED_LINEAR_STIFFNESS = 2000.0   # N / m
FIXED_LINEAR_DAMPING = 20.0
SOLVER_POSITION_ITERATIONS = 25
SOLVER_VELOCITY_ITERATIONS = 2
INSTALL_HINT = ("SAPIEN cannot render here: it needs a Vulkan device (a GPU driver, or Mesa's lavapipe >= 25: "
                "`apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1` on Debian 12; see `make setup`)")

_RENDER_ERROR: str | None = None     # why this process cannot render (tried once per process)
_STATE_IDS = iter(range(1, 1 << 62))


def _pose(position, quat_xyzw) -> sapien.Pose:
    q = np.asarray(quat_xyzw, dtype=np.float64)
    return sapien.Pose(np.asarray(position, dtype=np.float64), [q[3], q[0], q[1], q[2]])


def _xyzw(pose: sapien.Pose) -> tuple[np.ndarray, np.ndarray]:
    q = pose.q
    return np.asarray(pose.p, dtype=np.float64), np.array([q[1], q[2], q[3], q[0]], dtype=np.float64)


def _rpy_quat_wxyz(rpy) -> list[float]:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2), np.cos(y / 2), np.sin(y / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]


@dataclass
class _UrdfInfo:
    joints: list[str]                 # joint names in URDF order (PyBullet's joint/link numbering)
    children: list[str]               # the child link of each
    root: str
    inertial: dict[str, tuple[list[float], list[float]]]   # link -> (xyz, rpy) of <inertial><origin>
    without_visuals: str                                    # the URDF's text with no <visual>


def _urdf_info(path: str) -> _UrdfInfo:
    root = ET.parse(path).getroot()
    joints = root.findall("joint")
    children = [j.find("child").get("link") for j in joints]
    links = [lk.get("name") for lk in root.findall("link")]
    root_link = next(lk for lk in links if lk not in set(children))
    inertial = {}
    for lk in root.findall("link"):
        o = lk.find("inertial/origin")
        if o is not None:
            xyz = [float(v) for v in (o.get("xyz") or "0 0 0").split()]
            rpy = [float(v) for v in (o.get("rpy") or "0 0 0").split()]
            inertial[lk.get("name")] = (xyz, rpy)
    for lk in root.findall("link"):
        for v in lk.findall("visual"):
            lk.remove(v)
    text = ET.tostring(root, encoding="unicode")
    return _UrdfInfo([j.get("name") for j in joints], children, root_link, inertial, text)


@dataclass
class _Body:
    id: int
    entities: list[Any]                     # index 0: the root link / actor; i + 1: link i
    components: list[Any]                   # the physx component of each entity
    com: list[sapien.Pose]                  # URDF frame -> centre-of-mass frame of each
    art: Any = None                          # PhysxArticulation, or None for a single actor
    dof: list[int | None] = field(default_factory=list)   # joint i -> index in qpos (None: fixed)
    joints: list[Any] = field(default_factory=list)        # joint i -> PhysxArticulationJoint
    tendons: dict = field(default_factory=dict)             # (dof_a, dof_b) -> handle

    def link_entity(self, link: int):
        return self.entities[link + 1]

    def component(self, link: int):
        return self.components[link + 1]


@dataclass
class _Constraint:
    parent: int
    parent_link: int
    child: int
    child_link: int
    drive: Any
    child_entity: Any
    stiffness: float
    damping: float
    linear: tuple[float, float] | None = None


def _mesh_without_broken_materials(filename: str) -> str:
    """The mesh file, or a copy without its ``mtllib`` when that material file names textures
    that do not exist (pybullet_data's Panda collision meshes name a Windows path); SAPIEN's mesh
    loader refuses those, PyBullet ignores them."""
    try:
        with open(filename, errors="replace") as f:
            text = f.read()
    except OSError:
        return filename
    m = re.search(r"^mtllib\s+(.+?)\s*$", text, flags=re.M)
    if not m:
        return filename
    mtl = os.path.join(os.path.dirname(filename), m.group(1))
    broken = not os.path.exists(mtl)
    if not broken:
        with open(mtl, errors="replace") as f:
            for line in f:
                parts = line.split(None, 1)
                if parts and parts[0].startswith("map_") and len(parts) > 1:
                    tex = parts[1].strip()
                    if not os.path.exists(os.path.join(os.path.dirname(mtl), tex)):
                        broken = True
                        break
    if not broken:
        return filename
    from tasks.assets import cache_dir
    out = os.path.join(cache_dir(), "sapien_" + os.path.basename(os.path.dirname(filename)) + "_"
                       + os.path.basename(filename))
    if not os.path.exists(out):
        cleaned = re.sub(r"^(mtllib|usemtl)\s.*$", "", text, flags=re.M)
        tmp = out + ".tmp"
        with open(tmp, "w") as f:
            f.write(cleaned)
        os.replace(tmp, out)
    return out


class SapienSim(Sim):
    name = "sapien"

    def __init__(self, physics_hz: int = 240, render: bool | None = None,
                 solver_position_iterations: int = SOLVER_POSITION_ITERATIONS,
                 solver_velocity_iterations: int = SOLVER_VELOCITY_ITERATIONS, shader: str = "default"):
        """``render``: None renders when a Vulkan device is there (else ``render`` raises), False
        never builds render bodies (faster loading), True raises ``RendererUnavailable`` at once
        when no device is there."""
        global _RENDER_ERROR
        self.physics_hz = int(physics_hz)
        self.dt = 1.0 / self.physics_hz
        sapien.physx.set_body_config(solver_position_iterations=solver_position_iterations,
                                     solver_velocity_iterations=solver_velocity_iterations, sleep_threshold=0.0)
        sapien.physx.set_shape_config(contact_offset=CONTACT_OFFSET, rest_offset=0.0)
        systems = [sapien.physx.PhysxCpuSystem()]
        self._render_system = None
        self._render_error = "rendering disabled (SapienSim(render=False))" if render is False else None
        if render is not False:
            if _RENDER_ERROR is None:
                try:
                    sapien.render.set_camera_shader_dir(shader)
                    self._render_system = sapien.render.RenderSystem()
                except Exception as e:   # no Vulkan device, or one SAPIEN refuses
                    _RENDER_ERROR = f"{INSTALL_HINT} ({str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__})"
            if _RENDER_ERROR is not None:
                self._render_error = _RENDER_ERROR
                if render is True:
                    raise RendererUnavailable(_RENDER_ERROR)
            else:
                systems.append(self._render_system)
        self.scene = sapien.Scene(systems)
        self.scene.set_timestep(self.dt)
        if self._render_system is not None:
            self.scene.set_ambient_light([0.45, 0.45, 0.45])
            self.scene.add_directional_light([0.3, 0.6, -1.0], [0.75, 0.75, 0.75], shadow=False)
            self.scene.add_directional_light([-0.4, -0.3, -0.6], [0.25, 0.25, 0.25], shadow=False)
        self._bodies: dict[int, _Body] = {}
        self._next_id = 0
        self._entity_body: dict[int, tuple[int, int]] = {}     # per-scene entity id -> (body, link)
        self._seg_lut: np.ndarray | None = None
        self._constraints: dict[int, _Constraint] = {}
        self._next_constraint = 0
        self._states: dict[int, bytes] = {}
        self._materials: dict[float, Any] = {}
        self._step_contacts: list[Contact] | None = None     # of the last physics step (lazily read)
        self._stepped = False
        self._probe: list[Contact] | None = None             # of the current poses (lazily probed)
        self._cameras: dict[tuple[int, int], tuple[Any, Any]] = {}
        self._urdf_cache: dict[str, _UrdfInfo] = {}

    # ----------------------------------------------------------------------------- helpers
    def _changed(self) -> None:
        self._probe = None

    def _material(self, friction: float):
        key = round(float(friction), 6)
        m = self._materials.get(key)
        if m is None:
            m = self._materials[key] = sapien.physx.PhysxMaterial(key, key, 0.0)
        return m

    def _b(self, body: int) -> _Body:
        try:
            return self._bodies[body]
        except KeyError:
            raise ValueError(f"no body {body} in this SAPIEN world") from None

    @property
    def renders(self) -> bool:
        """Whether this world can render (a Vulkan device was found)."""
        return self._render_system is not None

    # ----------------------------------------------------------------------------- bodies
    def load_urdf(self, path, position, orientation=(0, 0, 0, 1), fixed=False, scale=1.0) -> int:
        info = self._urdf_cache.get(path)
        if info is None:
            info = self._urdf_cache[path] = _urdf_info(path)
        loader = self.scene.create_urdf_loader()
        loader.scale = float(scale)
        loader.fix_root_link = bool(fixed)
        loader.set_material(DEFAULT_FRICTION, DEFAULT_FRICTION, 0.0)
        if self._render_system is None:
            # no visuals at all: SAPIEN's loader makes render materials while parsing, and those
            # need a device (the same steps as ``URDFLoader.parse``, on the stripped text)
            loader.package_dir, loader.urdf_dir, loader.ignore_pairs = None, os.path.dirname(path), []
            arts, actors, _ = loader._parse_urdf(info.without_visuals)
        else:
            arts, actors, _ = loader.parse(path)
        builders = arts + actors
        if len(builders) != 1:
            raise ValueError(f"{path}: one body per URDF expected, SAPIEN's loader found {len(builders)}")
        builder = builders[0]
        for lb in getattr(builder, "link_builders", [builder]):
            if self._render_system is None:
                lb.visual_records = []
            else:
                for r in lb.visual_records:
                    if r.type == "file":
                        r.filename = _mesh_without_broken_materials(r.filename)
        bid = self._next_id
        self._next_id += 1

        def com_of(link_name: str) -> sapien.Pose:
            xyz, rpy = info.inertial.get(link_name, ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
            return sapien.Pose(np.asarray(xyz) * scale, _rpy_quat_wxyz(rpy))

        root_com = com_of(info.root)
        # ``position``/``orientation`` place the URDF frame of the root (as PyBullet's loadURDF does)
        builder.initial_pose = _pose(position, orientation)
        if arts:
            art = builder.build(fix_root_link=bool(fixed))
            by_name = {lk.name: lk for lk in art.links}
            links = [art.root] + [by_name[c] for c in info.children]
            active = [j.name for j in art.active_joints]
            joints_by_name = {j.name: j for j in art.joints}
            dof = [active.index(n) if n in active else None for n in info.joints]
            body = _Body(bid, [lk.entity for lk in links], list(links),
                         [root_com] + [com_of(c) for c in info.children], art=art, dof=dof,
                         joints=[joints_by_name[n] for n in info.joints])
            art.set_name(f"body{bid}")
            if fixed:   # the arms: gravity compensated
                for lk in art.links:
                    lk.disable_gravity = True
            # a tendon SAPIEN built for a <mimic> joint couples those two joints already
            for rec in getattr(builder, "mimic_joint_records", []):
                a, b = active.index(rec.mimic), active.index(rec.joint)
                body.tendons[(a, b)] = body.tendons[(b, a)] = ("mimic", rec.multiplier)
        else:
            if fixed:
                builder.set_physx_body_type("static")
                builder._auto_inertial = True     # a static actor has no mass (SAPIEN's builder would set one)
            entity = builder.build()
            comp = next(c for c in entity.components if isinstance(c, sapien.physx.PhysxRigidBaseComponent))
            body = _Body(bid, [entity], [comp], [root_com])
        # no self-collision inside a body (PyBullet's EXCLUDE_ALL_PARENTS leaves none in a chain);
        # group word 3 is the body, word 2 the "same body" bit SAPIEN's filter suppresses
        for comp in body.components:
            for s in comp.collision_shapes:
                g = s.get_collision_groups()
                s.set_collision_groups([g[0], g[1], g[2] | (1 << 30), bid + 1])
                s.set_contact_offset(CONTACT_OFFSET)
        for i, e in enumerate(body.entities):
            self._entity_body[e.per_scene_id] = (bid, i - 1)
        self._bodies[bid] = body
        self._seg_lut = None
        self._changed()
        return bid

    def remove(self, body: int) -> None:
        b = self._b(body)
        for cid in [c for c, k in self._constraints.items() if body in (k.parent, k.child)]:
            self.detach(cid)
        for e in b.entities:
            self._entity_body.pop(e.per_scene_id, None)
            self.scene.remove_entity(e)
        del self._bodies[body]
        self._seg_lut = None
        self._step_contacts = None
        self._changed()

    def bodies(self) -> list[int]:
        return sorted(self._bodies)

    def close(self) -> None:
        if getattr(self, "scene", None) is not None:
            self._cameras.clear()
            self._bodies.clear()
            self._constraints.clear()
            self._states.clear()
            try:
                self.scene.clear()
            except Exception:   # pragma: no cover - best effort
                pass
            self.scene = None

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.step()
        if n:
            self._step_contacts = None
            self._stepped = True
            self._changed()

    def _com_world(self, b: _Body, link: int) -> sapien.Pose:
        return b.link_entity(link).pose * b.com[link + 1]

    def get_pose(self, body, link=-1):
        b = self._b(body)
        pose = self._com_world(b, -1) if link == -1 else b.link_entity(link).pose
        return _xyzw(pose)

    def com_pose(self, body, link=-1):
        """Pose of the link's centre-of-mass frame (the frame constraints are expressed in)."""
        return _xyzw(self._com_world(self._b(body), link))

    def set_pose(self, body, position, orientation) -> None:
        b = self._b(body)
        pose = _pose(position, orientation) * b.com[0].inv()
        if b.art is not None:
            b.art.set_root_pose(pose)
            if not b.art.root.joint.type == "fixed":
                b.art.set_root_linear_velocity([0, 0, 0])
                b.art.set_root_angular_velocity([0, 0, 0])
            b.art.set_qvel(np.zeros(b.art.dof))
        else:
            b.entities[0].set_pose(pose)
            comp = b.components[0]
            if isinstance(comp, sapien.physx.PhysxRigidDynamicComponent):
                comp.set_linear_velocity([0, 0, 0])
                comp.set_angular_velocity([0, 0, 0])
        self._changed()

    def num_joints(self, body) -> int:
        return len(self._b(body).dof)

    def joint_name(self, body, joint) -> str:
        return self._b(body).joints[joint].name

    def aabb(self, body, link=None) -> tuple[np.ndarray, np.ndarray]:
        b = self._b(body)
        links = range(-1, len(b.dof)) if link is None else [link]
        boxes = []
        for lk in links:
            comp = b.component(lk)
            if comp.collision_shapes:
                boxes.append(np.asarray(comp.compute_global_aabb_tight(), dtype=np.float64))
        if not boxes:   # a link without collision shapes: its frame's origin
            p = self.get_pose(body, -1 if link is None else link)[0]
            return p.copy(), p.copy()
        return np.min([x[0] for x in boxes], axis=0), np.max([x[1] for x in boxes], axis=0)

    def set_colour(self, body, link, rgba) -> None:
        if self._render_system is None:
            return
        e = self._b(body).link_entity(link)
        for comp in e.components:
            if isinstance(comp, sapien.render.RenderBodyComponent):
                for shape in comp.render_shapes:
                    for part in (shape.parts if hasattr(shape, "parts") else [shape]):
                        part.material.base_color = list(rgba)

    def set_friction(self, body, link, lateral, spinning=None) -> None:
        mat = self._material(lateral)
        for s in self._b(body).component(link).collision_shapes:
            s.set_physical_material(mat)
            if spinning is not None:
                # torsional friction: PhysX's patch radius (torque = mu * radius * normal force)
                s.set_patch_radius(float(spinning) / max(float(lateral), 1e-6))
                s.set_min_patch_radius(float(spinning) / max(float(lateral), 1e-6))

    # ----------------------------------------------------------------------------- joints
    def _dofs(self, b: _Body, joints) -> list[int]:
        out = []
        for j in joints:
            d = b.dof[j]
            if d is None:
                raise ValueError(f"joint {j} ({b.joints[j].name}) is fixed")
            out.append(d)
        return out

    def joint_states(self, body, joints):
        b = self._b(body)
        joints = list(joints)
        if b.art is None:
            return np.zeros(len(joints)), np.zeros(len(joints))
        q, v = b.art.get_qpos(), b.art.get_qvel()
        pos = np.array([0.0 if b.dof[j] is None else q[b.dof[j]] for j in joints], dtype=np.float64)
        vel = np.array([0.0 if b.dof[j] is None else v[b.dof[j]] for j in joints], dtype=np.float64)
        return pos, vel

    def reset_joints(self, body, joints, positions) -> None:
        b = self._b(body)
        d = self._dofs(b, joints)
        q, v = b.art.get_qpos(), b.art.get_qvel()
        q[d] = np.asarray(positions, dtype=np.float32)
        v[d] = 0.0
        b.art.set_qpos(q)
        b.art.set_qvel(v)
        self._changed()

    def position_control(self, body, joints, targets, forces, gains=None) -> None:
        b = self._b(body)
        joints = list(joints)
        gains = [DEFAULT_GAIN] * len(joints) if gains is None else list(gains)
        for j, t, f, g in zip(joints, targets, forces, gains):
            jt = b.joints[j]
            damping = FINGER_DAMPING if jt.type == "prismatic" else ARM_DAMPING
            stiffness = damping * float(g) * self.physics_hz
            jt.set_drive_properties(stiffness, damping, float(f), "force")
            jt.set_drive_target(float(t))
            jt.set_drive_velocity_target(0.0)

    def free_joint(self, body, joint, friction_force: float = 0.0) -> None:
        jt = self._b(body).joints[joint]
        jt.set_drive_properties(0.0, FREE_DAMPING if friction_force > 0 else 0.0, float(friction_force), "force")
        jt.set_drive_velocity_target(0.0)

    def couple_joints(self, body, joint_a, joint_b, ratio: float = -1.0, max_force: float = 50.0) -> Any:
        """``ratio * q_a + q_b = 0`` (PyBullet's gear constraint): a fixed tendon; the one SAPIEN
        built from a ``<mimic>`` tag when that is the pair already."""
        b = self._b(body)
        da, db = self._dofs(b, [joint_a, joint_b])
        if (da, db) in b.tendons:
            return b.tendons[(da, db)]
        la, lb_ = b.joints[joint_a].child_link, b.joints[joint_b].child_link
        parent = b.joints[joint_a].parent_link
        if b.joints[joint_b].parent_link.index != parent.index:
            raise NotImplementedError("couple_joints: SAPIEN couples sibling joints only")
        b.art.create_fixed_tendon([parent, la, lb_], [0.0, float(ratio), 1.0], [0.0, 1.0 / float(ratio), 1.0],
                                  rest_length=0.0, stiffness=TENDON_STIFFNESS)
        handle = ("tendon", float(ratio))
        b.tendons[(da, db)] = b.tendons[(db, da)] = handle
        return handle

    # ----------------------------------------------------------------------------- contacts
    def _convert(self, contacts, dt: float) -> list[Contact]:
        out = []
        eb = self._entity_body
        for c in contacts:
            ka = eb.get(c.bodies[0].entity.per_scene_id)
            kb = eb.get(c.bodies[1].entity.per_scene_id)
            if ka is None or kb is None:
                continue
            for p in c.points:
                f = abs(float(np.dot(p.impulse, p.normal))) / dt if dt > 0 else 0.0
                out.append(Contact(ka[0], ka[1], kb[0], kb[1], float(p.separation), f))
        return out

    def _last_step_contacts(self) -> list[Contact]:
        if self._step_contacts is None:
            self._step_contacts = self._convert(self.scene.get_contacts(), self.dt) if self._stepped else []
        return self._step_contacts

    @staticmethod
    def _select(cs: list[Contact], body_a, body_b, link_a, link_b=None) -> list[Contact]:
        out = []
        for c in cs:
            if c.body_a != body_a:
                if c.body_b != body_a:
                    continue
                c = Contact(c.body_b, c.link_b, c.body_a, c.link_a, c.distance, c.normal_force)
            if body_b is not None and c.body_b != body_b:
                continue
            if link_a is not None and c.link_a != link_a:
                continue
            if link_b is not None and c.link_b != link_b:
                continue
            out.append(c)
        return out

    def contacts(self, body_a, body_b=None, link_a=None) -> list[Contact]:
        return self._select(self._last_step_contacts(), body_a, body_b, link_a)

    def _run_probe(self, bodies_to_widen=(), offset: float | None = None) -> list[Contact]:
        """PhysX's narrow phase at the current poses: one step between a pack and an unpack."""
        system = self.scene.physx_system
        self._last_step_contacts()     # read before the probe replaces PhysX's contact report
        widened = []
        if offset is not None:
            for bid in bodies_to_widen:
                for comp in self._bodies[bid].components:
                    for s in comp.collision_shapes:
                        widened.append((s, s.get_contact_offset()))
                        s.set_contact_offset(offset)
        state = system.pack()
        try:
            self.scene.step()
            found = self._convert(self.scene.get_contacts(), 0.0)
        finally:
            system.unpack(state)
            for s, o in widened:
                s.set_contact_offset(o)
        return found

    def collision_detection(self) -> None:
        if self._probe is None:
            self._probe = self._run_probe()

    def box_overlaps(self, body, link, position, orientation, half_extents) -> bool:
        """PhysX's narrow phase again: a box actor is added for one probe step (packed and
        unpacked around it, as ``closest`` probes) and removed; the link overlaps the box when a
        contact point between the two has negative separation. The box is dynamic, so static
        actors are tested too (PhysX pairs nothing with a kinematic one)."""
        target = self._b(body).link_entity(link).per_scene_id
        self._last_step_contacts()     # read before the probe replaces PhysX's contact report
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=[float(h) for h in half_extents])
        builder.set_physx_body_type("dynamic")
        builder.initial_pose = _pose(position, orientation)
        box = builder.build(name="box_overlaps")
        system = self.scene.physx_system
        state = system.pack()
        try:
            self.scene.step()
            hit = False
            for c in self.scene.get_contacts():
                pair = {c.bodies[0].entity.per_scene_id, c.bodies[1].entity.per_scene_id}
                if pair == {box.per_scene_id, target} and any(p.separation < 0.0 for p in c.points):
                    hit = True
                    break
        finally:
            system.unpack(state)
            self.scene.remove_entity(box)
        return hit

    def closest(self, body_a, body_b, distance, link_a=None, link_b=None) -> list[Contact]:
        distance = float(distance)
        if distance > 2 * CONTACT_OFFSET:
            found = self._run_probe((body_a, body_b), distance / 2 + 1e-4)
        else:
            self.collision_detection()
            found = self._probe
        pairs: dict[tuple[int, int], Contact] = {}
        for c in self._select(found, body_a, body_b, link_a, link_b):
            if c.distance < distance:
                k = (c.link_a, c.link_b)
                if k not in pairs or c.distance < pairs[k].distance:
                    pairs[k] = Contact(c.body_a, c.link_a, c.body_b, c.link_b, c.distance, 0.0)
        return list(pairs.values())

    def save_state(self) -> int:
        sid = next(_STATE_IDS)
        self._states[sid] = self.scene.physx_system.pack()
        return sid

    def restore_state(self, state: int) -> None:
        self.scene.physx_system.unpack(self._states[state])
        self._changed()

    def remove_state(self, state: int) -> None:
        self._states.pop(state, None)

    # ----------------------------------------------------------------------------- constraints
    def _constraint(self, parent, parent_link, child, child_link, frame_parent: sapien.Pose,
                    frame_child: sapien.Pose, max_force: float, stiffness: float, damping: float,
                    linear: tuple[float, float] | None = None) -> int:
        """A D6 joint: linear axes locked (or, with ``linear`` = (stiffness, damping), held by
        force-limited drives), orientation held by a torque-limited slerp drive. Frames are
        centre-of-mass frames (PyBullet's), converted to SAPIEN's link frames."""
        pb, cb = self._b(parent), self._b(child)
        ccomp, pcomp = cb.component(child_link), pb.component(parent_link)
        drive = sapien.physx.PhysxDriveComponent(ccomp)
        drive.parent = pcomp
        drive.pose_in_parent = pb.com[parent_link + 1] * frame_parent
        drive.pose_in_child = cb.com[child_link + 1] * frame_child
        entity = cb.link_entity(child_link)
        entity.add_component(drive)
        if linear is None:
            drive.set_limit_x(0, 0)
            drive.set_limit_y(0, 0)
            drive.set_limit_z(0, 0)
        else:
            drive.set_drive_property_x(linear[0], linear[1], float(max_force), "force")
            drive.set_drive_property_y(linear[0], linear[1], float(max_force), "force")
            drive.set_drive_property_z(linear[0], linear[1], float(max_force), "force")
        drive.set_drive_property_slerp(stiffness, damping, float(max_force), "force")
        drive.set_drive_target(sapien.Pose())
        cid = self._next_constraint
        self._next_constraint += 1
        self._constraints[cid] = _Constraint(parent, parent_link, child, child_link, drive, entity, stiffness, damping,
                                             linear)
        self._changed()
        return cid

    def attach(self, parent, parent_link, child, child_link=-1, max_force=500.0) -> int:
        pb, cb = self._b(parent), self._b(child)
        rel = self._com_world(pb, parent_link).inv() * self._com_world(cb, child_link)
        return self._constraint(parent, parent_link, child, child_link, rel, sapien.Pose(), max_force,
                                ATTACH_STIFFNESS, ATTACH_DAMPING)

    def fixed_constraint(self, parent, child, rel_position, rel_orientation, max_force=500.0) -> int:
        return self._constraint(parent, -1, child, -1, _pose(rel_position, rel_orientation), sapien.Pose(), max_force,
                                FIXED_STIFFNESS, FIXED_DAMPING, (FIXED_LINEAR_STIFFNESS, FIXED_LINEAR_DAMPING))

    def move_constraint(self, cid, rel_position, rel_orientation, max_force=None) -> None:
        """As PyBullet's ``changeConstraint(jointChildPivot, jointChildFrameOrientation)``: the
        joint's frame on the child (in its centre-of-mass frame) becomes the given pose."""
        k = self._constraints[cid]
        cb = self._b(k.child)
        k.drive.set_pose_in_child(cb.com[k.child_link + 1] * _pose(rel_position, rel_orientation))
        if max_force is not None:
            k.drive.set_drive_property_slerp(k.stiffness, k.damping, float(max_force), "force")
            if k.linear is not None:
                for axis in ("x", "y", "z"):
                    getattr(k.drive, f"set_drive_property_{axis}")(k.linear[0], k.linear[1], float(max_force), "force")
        self._changed()

    def detach(self, constraint) -> None:
        k = self._constraints.pop(constraint, None)
        if k is None:
            return
        try:
            k.child_entity.remove_component(k.drive)
        except Exception:   # the child was removed with its joints
            pass
        self._changed()

    # ----------------------------------------------------------------------------- rendering
    def _lut(self) -> np.ndarray:
        if self._seg_lut is None:
            n = max(self._entity_body, default=0) + 1
            lut = np.full(n + 1, -1, dtype=np.int32)
            for eid, (bid, _) in self._entity_body.items():
                lut[eid] = bid
            self._seg_lut = lut
        return self._seg_lut

    def _camera(self, width: int, height: int):
        cam = self._cameras.get((width, height))
        if cam is None:
            entity = sapien.Entity()
            comp = sapien.render.RenderCameraComponent(width, height)
            entity.add_component(comp)
            entity.name = f"camera_{width}x{height}"
            self.scene.add_entity(entity)
            cam = self._cameras[(width, height)] = (entity, comp)
        return cam

    def render(self, width, height, intrinsics, extrinsics, near, far) -> RenderResult:
        if self._render_system is None:
            raise RendererUnavailable(self._render_error or INSTALL_HINT)
        K = np.asarray(intrinsics, dtype=np.float64)
        ext = np.asarray(extrinsics, dtype=np.float64)
        entity, cam = self._camera(int(width), int(height))
        # SAPIEN's pixel (u, v) has its centre at (j + 0.5, i + 0.5); base.py's at (j, i)
        cam.set_perspective_parameters(float(near), float(far), float(K[0, 0]), float(K[1, 1]),
                                       float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5, float(K[0, 1]))
        R = ext[:3, :3]
        # SAPIEN's camera frame: x forward, y left, z up; OpenCV's: x right, y down, z forward
        Rs = np.stack([R[:, 2], -R[:, 0], -R[:, 1]], axis=1)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rs, ext[:3, 3]
        entity.set_pose(sapien.Pose(T))
        self.scene.update_render()     # bodies and the camera to their current poses
        cam.take_picture()
        rgba = cam.get_picture("Color")
        pos = cam.get_picture("Position")
        seg = cam.get_picture("Segmentation")
        rgb = (np.clip(rgba[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        hit = pos[..., 3] < 1.0
        depth = np.where(hit, -pos[..., 2], far).astype(np.float32)
        ids = seg[..., 1].astype(np.int64)
        lut = self._lut()
        ids = np.where(ids < len(lut), ids, len(lut) - 1)
        body = np.where(hit, lut[ids], -1).astype(np.int32)
        return RenderResult(rgb=np.ascontiguousarray(rgb), depth=depth, seg=body)


__all__ = ["SapienSim", "CONTACT_OFFSET"]
