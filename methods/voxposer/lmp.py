"""VoxPoser's language-model programs (LMPs), written out as plain Python.

In VoxPoser a planner LMP breaks the instruction into sub-goals ("grasp the drawer handle",
"move 20cm along the drawer's opening direction", ...) and composer LMPs turn each into value maps
by calling perception (``detect``) and writing into the maps. The paper prompted an LLM for
these programs; here ``ScriptedLMP`` holds, per task, the program such an LLM would have
written, as documented functions over :class:`methods.voxposer.perceive.PerceivedScene`: every
point they use is a perceived one (detections and their geometric parts), never the simulator's
ground truth. ``make_lmp("scripted")`` returns it. ``make_lmp("openai", ...)`` returns
:class:`methods.voxposer.chat_lmp.ChatLMP`: the programs written by a language model behind an
OpenAI-compatible endpoint from the official prompts, run in a sandbox. A model read from a local
directory (``lmp_path``) has no backend here; asking for one fails with a clear error (nothing is
ever downloaded).

A program returns a list of *phases*; a phase is a list of :class:`SubGoal` (at most one per
arm) that the arms carry out together. The programs follow the tasks' scripted experts
(``tasks/<task>.py`` ``expert``, after the official benchmark): one arm at a time, the stabilizing
arm first, the same grasps, pre-grasp offsets, pull and lift distances. A keyframe moves, then
sets the gripper (PerAct's order), so "move to the handle and close" is one keyframe. A target
that depends on what earlier phases did (where the drawer ended up, where the lifted cube is) is
a function of the scene perceived again when its phase starts (VoxPoser's composers call
``detect`` every time), with the grippers' poses (proprioception) in it.
"""
from __future__ import annotations

import hashlib
import inspect
import os
import sys
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from methods.config import ConfigError
from tasks.base import down_quat, gripper_quat
from tasks.robot import TIP_OFFSET

__all__ = ["SubGoal", "LanguageModelProgram", "ScriptedLMP", "LMPError", "make_lmp", "PROGRAMS",
           "HANDOVER_START", "HANDOVER_PAST", "HANDOVER_Z"]

# Hand Over Item's meeting points, the expert's (after the official task, whose points are fixed
# offsets from the cube's start): the stabilizing arm lifts the cube 25 cm straight up and turns
# its gripper horizontal; the acting arm comes in along the arms' line HANDOVER_Z up, from its
# start point HANDOVER_START[acting] towards its own side of the cube's start to HANDOVER_PAST
# [acting] beyond it (the fingertips' points: the grasp frame stops tasks.robot.TIP_OFFSET short),
# and carries the cube back to the start point.
HANDOVER_START = {"right": 0.14002, "left": 0.13002}
HANDOVER_PAST = {"right": 0.02898, "left": 0.02998}
HANDOVER_Z = 0.2716


class LMPError(ConfigError):
    """A language-model program cannot be built (the message names the option)."""


@dataclass
class SubGoal:
    """One arm's sub-goal: the affordance target and what the rotation and gripper maps hold.

    ``target``: world point to reach (the affordance), or a function of the scene perceived when
    the phase starts (``target(scene) -> point``); or ``offset``: a displacement from the
    gripper's position when the phase starts. ``rotation``: the quaternion (xyzw) the rotation
    map holds, or a list of equivalent ones (symmetric grasps; the first the arm's inverse
    kinematics reaches from its rest pose is taken, as the experts choose), or None: keep the
    current one. ``turn``: instead, the current orientation turned by this angle (rad) about the
    world's z axis (anticlockwise seen from above). ``gripper_open``: the gripper map's value at
    the target (None: keep). ``plan``: True plans over the value maps (avoiding the ``avoid``
    entities); False moves straight (short approach / pull / lift motions). ``avoidance``: a
    (map_size,)*3 map in [0, 1] added to the avoidance map (a language model's program writes it)."""
    arm: str
    instruction: str
    target: object = None
    offset: np.ndarray | None = None
    rotation: object = None
    gripper_open: bool | None = None
    plan: bool = False
    avoid: tuple[str, ...] = ()
    turn: float | None = None
    avoidance: np.ndarray | None = None

    def __post_init__(self):
        if (self.target is None) == (self.offset is None):
            raise ValueError("SubGoal: give exactly one of target and offset")
        if self.turn is not None and self.rotation is not None:
            raise ValueError("SubGoal: give at most one of rotation and turn")


Phase = list


class LanguageModelProgram(ABC):
    """Instruction + perceived scene -> phases of sub-goals."""
    name: str = "lmp"

    @abstractmethod
    def program(self, task: str, acting_arm: str, scene, goal: str | None = None) -> list[Phase]:
        """The phases for ``task`` with ``acting_arm`` acting (``goal``: the episode's language goal)."""

    @property
    def source(self) -> str:
        """What wrote the programs (recorded with the results)."""
        return self.name


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


def _yaw(v) -> float:
    return float(np.arctan2(v[1], v[0]))


# ------------------------------------------------------------------------------ the programs
def _handle_quats(n) -> list[np.ndarray]:
    """The two mirror horizontal grasps of a vertical handle bar: the gripper pointing into the
    front (-n), the fingers closing horizontally."""
    closing = np.array([-n[1], n[0], 0.0])
    return [gripper_quat(-n, closing), gripper_quat(-n, -closing)]


def open_drawer(acting: str, scene) -> list[Phase]:
    """"Hold the drawer with the stabilizing hand and open the bottom drawer with the acting hand."

    stabilizing arm first: to 4 cm above the cabinet top's centre (planned around the cabinet),
    closing the gripper there, then down onto the top (a press, 1 mm above the plate: its
    fingertips on it), where it stays. acting arm: to 10 cm in front of the bottom drawer's
    handle (planned around the cabinet), the gripper pointing into the front with the fingers
    closing horizontally; in to the handle and close; pull 16 cm along the front normal."""
    S = _other(acting)
    n = scene.front_normal()
    top = scene.top_centre()
    qs = down_quat(_yaw(n) + np.pi / 2)
    h = scene.handle("bottom")
    qh = _handle_quats(n)
    return [
        [SubGoal(S, "move 4cm above the cabinet top's centre and close the gripper", target=top + [0, 0, 0.04],
                 rotation=qs, gripper_open=False, plan=True, avoid=("cabinet",))],
        [SubGoal(S, "press down on the cabinet top", target=top + [0, 0, 0.001], rotation=qs, gripper_open=False)],
        [SubGoal(acting, "move to 10cm in front of the bottom drawer's handle", target=h + n * 0.10, rotation=qh,
                 gripper_open=True, plan=True, avoid=("cabinet",))],
        [SubGoal(acting, "move to the handle and grasp it", target=h, gripper_open=False)],
        [SubGoal(acting, "pull the drawer 16cm along its opening direction", offset=n * 0.16, gripper_open=False)],
    ]


def put_item_in_drawer(acting: str, scene) -> list[Phase]:
    """"Open the top drawer with the stabilizing hand and put the item in the top drawer with the
    acting hand."

    stabilizing arm first: to 10 cm in front of the top drawer's handle (planned around the
    cabinet), in to it and close, pull 17 cm along the front normal, and keep holding it. acting
    arm: top-down to 8.6 cm above the item (on the cabinet top; the fingers along its faces;
    planned), down to its centre and close, lift 8.6 cm; then, perceiving where the drawer is
    now (the stabilizing gripper holds its handle: the drawer's front is the handle's standoff
    behind it), to 10 cm above the drop point (9 cm behind the drawer's front on its centre line,
    8 cm above its floor: the top handle's height less half a drawer), down to it, open, lift
    10 cm."""
    S = _other(acting)
    n = scene.front_normal()
    h = scene.handle("top")
    qh = _handle_quats(n)
    standoff = scene.handle_standoff()
    floor = h[2] - scene.drawer_height() / 2
    ip = scene.object_centre("item", "item")
    yaw = scene.object_yaw("item", "item")
    qi = [down_quat(yaw + k * np.pi / 2) for k in range(4)]

    def drop(now) -> np.ndarray:
        front = now.gripper_position(S) - n * standoff
        p = front - n * 0.09
        return np.array([p[0], p[1], floor + 0.08])

    return [
        [SubGoal(S, "move to 10cm in front of the top drawer's handle", target=h + n * 0.10, rotation=qh,
                 gripper_open=True, plan=True, avoid=("cabinet",))],
        [SubGoal(S, "move to the handle and grasp it", target=h, gripper_open=False)],
        [SubGoal(S, "pull the top drawer 17cm along its opening direction", offset=n * 0.17, gripper_open=False)],
        [SubGoal(acting, "move 8.6cm above the item", target=ip + [0, 0, 0.086], rotation=qi, gripper_open=True,
                 plan=True, avoid=("cabinet",))],
        [SubGoal(acting, "move to the item and grasp it", target=ip, gripper_open=False)],
        [SubGoal(acting, "lift the item 8.6cm", offset=np.array([0, 0, 0.086]), gripper_open=False)],
        [SubGoal(acting, "move 10cm above the open top drawer", target=lambda now: drop(now) + [0, 0, 0.10],
                 gripper_open=False, plan=True, avoid=("cabinet",))],
        [SubGoal(acting, "lower the item into the drawer", target=drop, gripper_open=False)],
        [SubGoal(acting, "release the item", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(acting, "lift away", offset=np.array([0, 0, 0.10]), gripper_open=True)],
    ]


def open_jar(acting: str, scene) -> list[Phase]:
    """"Grasp the jar with the stabilizing hand and grasp the lid with the acting hand to unscrew it
    anticlockwise until it is removed."

    stabilizing arm first: a horizontal side grasp of the jar's body 2.5 cm under its top (just
    under the lid), approaching along the line from its base to the jar, from 15 cm out (planned
    around the jar); in and close, and keep holding. acting arm: top-down 10 cm above the lid's
    centre, the fingers closing at -70 degrees yaw (or a quarter turn from it, whichever the arm
    reaches; planned); down to the lid's centre and close; turn 140 degrees anticlockwise (seen
    from above), rising 4 mm with the thread; lift to 15 cm above where it grasped."""
    from methods.perception.roles import BASES
    S = _other(acting)
    jar_top = scene.object_top("jar", "jar")
    lid_top = scene.object_top("lid", "lid")
    lc = scene.object_centre("lid", "lid")
    jc = lc   # the jar's axis: the lid's centre (its disc is seen whole from above; the body only from one side)
    d = jc[:2] - np.asarray(BASES[S], float)[:2]
    d = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
    closing = np.array([-d[1], d[0], 0.0])
    grasp_s = np.array([jc[0], jc[1], jar_top - 0.025])
    qs = [gripper_quat(d, closing), gripper_quat(d, -closing)]
    lid_c = np.array([lc[0], lc[1], 0.5 * (jar_top + lid_top)])
    twist = np.deg2rad(140.0)
    qa = [down_quat(-twist / 2 + k * np.pi / 2) for k in range(4)]
    return [
        [SubGoal(S, "move to 15cm from the jar's side", target=grasp_s - d * 0.15, rotation=qs, gripper_open=True,
                 plan=True, avoid=("jar", "lid"))],
        [SubGoal(S, "move to the jar and grasp it", target=grasp_s, gripper_open=False)],
        [SubGoal(acting, "move 10cm above the lid", target=lid_c + [0, 0, 0.10], rotation=qa, gripper_open=True,
                 plan=True, avoid=("jar", "lid"))],
        [SubGoal(acting, "move to the lid and grasp it", target=lid_c, gripper_open=False)],
        [SubGoal(acting, "turn the lid 140 degrees anticlockwise", offset=np.array([0, 0, 0.004]), turn=twist,
                 gripper_open=False)],
        [SubGoal(acting, "lift the lid away", offset=np.array([0, 0, 0.146]), gripper_open=False)],
    ]


def hand_over_item(acting: str, scene) -> list[Phase]:
    """"Grasp the block with the stabilizing hand and hand it over to the acting hand."

    stabilizing arm first: top-down 13 cm above the cube's centre (the fingers closing on the
    faces towards and away from the camera, leaving the side faces to the acting hand; planned),
    down to 1.3 cm below its centre and close, lift 25 cm straight up, then turn the gripper
    horizontal, pointing along the arms' line at the acting arm (the fingers closing vertically).
    acting arm: horizontal, pointing at the stabilizing arm, fingers closing on the cube's side
    faces, to its start point (HANDOVER_START towards its own side of where the cube started,
    HANDOVER_Z up; planned around the cube), in to HANDOVER_PAST beyond the cube's start and
    close; the stabilizing arm opens; the acting arm carries the cube back to its start point."""
    S = _other(acting)
    s = 1.0 if acting == "left" else -1.0
    bc = scene.object_centre("cube", "block")
    yaw = scene.object_yaw("cube", "block")
    yaws = [yaw + k * np.pi / 2 for k in range(4)]
    yx = min(yaws, key=lambda a: abs(np.sin(a)))       # the fingers closing along x
    qs = [down_quat(yx), down_quat(yx + np.pi)]
    grasp_s = bc + [0, 0, -0.013 + TIP_OFFSET]         # the fingertips 1.3 cm below the centre
    towards = np.array([0.0, s, 0.0])                  # from the stabilizing arm to the acting arm
    q_turned = [gripper_quat(towards, (0, 0, 1)), gripper_quat(towards, (0, 0, -1))]
    qa = [gripper_quat(-towards, (-s, 0, 0)), gripper_quat(-towards, (s, 0, 0))]
    start = np.array([bc[0], bc[1] + s * (HANDOVER_START[acting] + TIP_OFFSET), HANDOVER_Z])
    grasp_a = np.array([bc[0], bc[1] - s * (HANDOVER_PAST[acting] - TIP_OFFSET), HANDOVER_Z])
    return [
        [SubGoal(S, "move 13cm above the block", target=grasp_s + [0, 0, 0.143], rotation=qs, gripper_open=True,
                 plan=True, avoid=("cube",))],
        [SubGoal(S, "move to the block and grasp it", target=grasp_s, gripper_open=False)],
        [SubGoal(S, "lift the block 25cm", offset=np.array([0, 0, 0.25]), gripper_open=False)],
        [SubGoal(S, f"turn the gripper horizontal, pointing at the {acting} arm", offset=np.zeros(3),
                 rotation=q_turned, gripper_open=False)],
        [SubGoal(acting, "move to the start point beside the block", target=start, rotation=qa, gripper_open=True,
                 plan=True, avoid=("cube",))],
        [SubGoal(acting, "move in to the block and grasp it", target=grasp_a, gripper_open=False)],
        [SubGoal(S, "release the block", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(acting, "carry the block back to the start point", target=start, gripper_open=False)],
    ]


PROGRAMS = {"open_drawer": open_drawer, "put_item_in_drawer": put_item_in_drawer, "open_jar": open_jar,
            "hand_over_item": hand_over_item}


class ScriptedLMP(LanguageModelProgram):
    """The per-task programs above (what an LLM would have written for VoxPoser's prompts)."""
    name = "scripted"

    def program(self, task: str, acting_arm: str, scene, goal: str | None = None) -> list[Phase]:
        if task not in PROGRAMS:
            raise KeyError(f"no language-model program for task {task!r}; known: {', '.join(PROGRAMS)}")
        return PROGRAMS[task](acting_arm, scene)

    @property
    def source(self) -> str:
        """``scripted:<sha1 of this module's text, 10 hex>`` (names the exact program text, its
        helpers and constants included)."""
        text = inspect.getsource(sys.modules[__name__])
        return "scripted:" + hashlib.sha1(text.encode()).hexdigest()[:10]


def make_lmp(kind: str = "scripted", path: str | None = None, **chat) -> LanguageModelProgram:
    """``"scripted"``: :class:`ScriptedLMP`; ``"openai"``: :class:`methods.voxposer.chat_lmp.ChatLMP`
    over ``chat``'s endpoint settings (``base_url``, ``model``, ``api_key_env``, ``cache_dir``,
    ``time_s``, ``memory_mb``). A ``path`` asks for a language model read from a local directory,
    which this project has no backend for: a clear error."""
    if path is not None:
        if not os.path.isdir(os.fspath(path)):
            raise LMPError(f"lmp_path: no language model directory at {path}")
        raise LMPError(f"lmp_path: {path} exists, but no backend runs a model from a directory "
                       "(lmp: openai asks an OpenAI-compatible server, e.g. vLLM or llama.cpp serving it)")
    if kind == "scripted":
        return ScriptedLMP()
    if kind == "openai":
        from methods.voxposer.chat_lmp import make_chat_lmp
        return make_chat_lmp(**chat)
    raise LMPError(f"lmp: unknown program source {kind!r}; known: scripted, openai")
