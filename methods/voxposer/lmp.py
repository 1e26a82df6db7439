"""VoxPoser's language-model programs (LMPs), written out as plain Python.

In VoxPoser a planner LMP breaks the instruction into sub-goals ("grasp the drawer handle",
"move 20cm along the drawer's opening direction", ...) and composer LMPs turn each into value maps
by calling perception (``detect``) and writing into the maps. The paper prompted an LLM for
these programs; here ``ScriptedLMP`` holds, per task, the program such an LLM would have
written, as documented functions over :class:`methods.voxposer.perceive.PerceivedScene`: every
point they use is a perceived one (detections and their geometric parts), never the simulator's
ground truth. ``make_lmp("scripted")`` returns it. A real language model would be another
``LanguageModelProgram`` loaded from a local path (``make_lmp("local", path=...)``); no such
backend is built in this project, and asking for one fails with a clear error (nothing is ever
downloaded).

A program returns a list of *phases*; a phase is a list of :class:`SubGoal` (at most one per
arm) that the two arms carry out concurrently.
"""
from __future__ import annotations

import hashlib
import inspect
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from methods.config import ConfigError
from tasks.base import down_quat, gripper_quat

__all__ = ["SubGoal", "LanguageModelProgram", "ScriptedLMP", "LMPError", "make_lmp", "PROGRAMS",
           "HANDOVER_POINT"]

#: where the block changes hands (between the arms, 32 cm above the table): the LMP's choice.
HANDOVER_POINT = np.array([0.0, 0.0, 0.32])


class LMPError(ConfigError):
    """A language-model program cannot be built (the message names the option)."""


@dataclass
class SubGoal:
    """One arm's sub-goal: the affordance target and what the rotation and gripper maps hold.

    ``target``: world point to reach (the affordance), or ``offset``: a displacement from the
    gripper's position when the phase starts. ``rotation``: the quaternion (xyzw) the rotation
    map holds (None: keep the current one). ``gripper_open``: the gripper map's value at the
    target (None: keep). ``plan``: True plans over the value maps (avoiding the ``avoid``
    entities); False moves straight (short approach / pull / lift motions)."""
    arm: str
    instruction: str
    target: np.ndarray | None = None
    offset: np.ndarray | None = None
    rotation: np.ndarray | None = None
    gripper_open: bool | None = None
    plan: bool = False
    avoid: tuple[str, ...] = ()

    def __post_init__(self):
        if (self.target is None) == (self.offset is None):
            raise ValueError("SubGoal: give exactly one of target and offset")


Phase = list


class LanguageModelProgram(ABC):
    """Instruction + perceived scene -> phases of sub-goals."""
    name: str = "lmp"

    @abstractmethod
    def program(self, task: str, acting_arm: str, scene) -> list[Phase]: ...

    @property
    def source(self) -> str:
        """What wrote the programs (recorded with the results)."""
        return self.name


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


def _yaw(v) -> float:
    return float(np.arctan2(v[1], v[0]))


# ------------------------------------------------------------------------------ the programs
def open_drawer(acting: str, scene) -> list[Phase]:
    """"Open the bottom drawer with the acting arm while the other arm holds the cabinet top."

    acting arm: 10 cm in front of the bottom drawer's handle (planned around the cabinet), facing
    it with the fingers closing horizontally and the hand's x axis pointing down (the wrist's
    upright pose for a frontal grasp, whichever arm acts); in to the handle; close; pull 16 cm along the front
    normal; release; back off. stabilizing arm: closed gripper 10 cm above the press point on
    the top plate (planned), then down onto it (0.4 cm into the plate: a firm press)."""
    S = _other(acting)
    n = scene.front_normal()
    h = scene.handle("bottom")
    closing = np.array([-n[1], n[0], 0.0])
    qh = gripper_quat(-n, -closing)   # into the front, fingers horizontal, the hand's x axis down
    sp = scene.press_point(S)
    qs = down_quat(_yaw(n) + np.pi / 2)
    return [
        [SubGoal(acting, "move to 10cm in front of the bottom drawer's handle", target=h + n * 0.10, rotation=qh,
                 gripper_open=True, plan=True, avoid=("cabinet",)),
         SubGoal(S, "move above the cabinet top, gripper closed", target=sp + [0, 0, 0.10], rotation=qs,
                 gripper_open=False, plan=True, avoid=("cabinet",))],
        [SubGoal(acting, "move to the handle", target=h, rotation=qh, gripper_open=True),
         SubGoal(S, "press down on the cabinet top", target=sp + [0, 0, -0.004], rotation=qs, gripper_open=False)],
        [SubGoal(acting, "grasp the handle", offset=np.zeros(3), gripper_open=False)],
        [SubGoal(acting, "pull the drawer 16cm along its opening direction", offset=n * 0.16, gripper_open=False)],
        [SubGoal(acting, "release the handle", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(acting, "back away from the drawer", offset=n * 0.06 + [0, 0, 0.05], gripper_open=True)],
    ]


def put_item_in_drawer(acting: str, scene) -> list[Phase]:
    """"Open the top drawer with the acting arm and put the item in it with the other arm."

    acting arm: pre-grasp 10 cm in front of the top handle, grasp, pull 18 cm, release, back off.
    other arm: top-down above the item (on the cabinet top), grasp it, lift 12 cm; once the drawer
    is open, move above the drawer's inside (5 cm in front of the carcass's front face, on the
    cabinet's centre line), lower it to just above the drawer floor (the top handle's height
    less half a drawer, the drawer height being the handles' spacing), release, lift away."""
    S = _other(acting)
    n = scene.front_normal()
    h = scene.handle("top")
    closing = np.array([-n[1], n[0], 0.0])
    qh = gripper_quat(-n, -closing)   # into the front, fingers horizontal, the hand's x axis down
    ip = scene.object_centre("item", "item")
    itop = scene.object_top("item", "item")
    ih = max(itop - ip[2], 0.01)
    qi = down_quat(scene.object_yaw("item", "item"))
    grasp = np.array([ip[0], ip[1], itop - min(ih, 0.02)])
    ext = scene.cabinet_extent()
    dh = scene.drawer_height()
    centre_w = 0.5 * (ext["w_lo"] + ext["w_hi"])
    floor = h[2] - dh / 2 + 0.012
    target = scene._world(ext["face_u"] + 0.05, centre_w, floor + ih + 0.015)
    return [
        [SubGoal(acting, "move to 10cm in front of the top drawer's handle", target=h + n * 0.10, rotation=qh,
                 gripper_open=True, plan=True, avoid=("cabinet",)),
         SubGoal(S, "move 10cm above the item", target=grasp + [0, 0, 0.10], rotation=qi, gripper_open=True,
                 plan=True, avoid=("cabinet",))],
        [SubGoal(acting, "move to the handle", target=h, rotation=qh, gripper_open=True),
         SubGoal(S, "move to the item", target=grasp, rotation=qi, gripper_open=True)],
        [SubGoal(acting, "grasp the handle", offset=np.zeros(3), gripper_open=False),
         SubGoal(S, "grasp the item", offset=np.zeros(3), gripper_open=False)],
        [SubGoal(acting, "pull the drawer 18cm along its opening direction", offset=n * 0.18, gripper_open=False),
         SubGoal(S, "lift the item 12cm", offset=np.array([0, 0, 0.12]), gripper_open=False)],
        [SubGoal(acting, "release the handle", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(acting, "back away from the drawer", offset=n * 0.08 + [0, 0, -0.02], gripper_open=True)],
        [SubGoal(S, "move above the open drawer", target=target + [0, 0, 0.12], gripper_open=False, plan=True,
                 avoid=("cabinet",))],
        [SubGoal(S, "lower the item into the drawer", target=target, gripper_open=False)],
        [SubGoal(S, "release the item", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(S, "lift away", offset=np.array([0, 0, 0.12]), gripper_open=True)],
    ]


def open_jar(acting: str, scene) -> list[Phase]:
    """"Unscrew the jar's lid with the acting arm while the other arm holds the jar."

    other arm: a horizontal side grasp of the jar at mid height (at most 5 cm up), approaching
    along the line from its base to the jar, from 10 cm out (planned around the jar). acting
    arm: top-down 12 cm above the lid, fingers closing at -70 degrees yaw, down onto the lid,
    close, turn 140 degrees anticlockwise (seen from above), lift 15 cm."""
    from methods.perception.roles import BASES
    S = _other(acting)
    jc = scene.object_centre("jar", "jar")
    lid_top = scene.object_top("lid", "lid")
    jar_top = scene.object_top("jar", "jar")
    lc = scene.object_centre("lid", "lid")
    d = jc[:2] - np.asarray(BASES[S], float)[:2]
    d = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
    closing = np.array([-d[1], d[0], 0.0])
    grasp_s = np.array([jc[0], jc[1], min(jar_top * 0.5, 0.05)])
    qs = gripper_quat(d, closing)
    lid_c = np.array([lc[0], lc[1], 0.5 * (jar_top + lid_top)])
    twist = np.deg2rad(140.0)
    yaw0 = -twist / 2
    qa0, qa1 = down_quat(yaw0), down_quat(yaw0 + twist)
    return [
        [SubGoal(S, "move to 10cm from the jar's side", target=grasp_s - d * 0.10, rotation=qs, gripper_open=True,
                 plan=True, avoid=("jar", "lid")),
         SubGoal(acting, "move 12cm above the lid", target=lid_c + [0, 0, 0.12], rotation=qa0, gripper_open=True,
                 plan=True, avoid=("jar", "lid"))],
        [SubGoal(S, "move to the jar", target=grasp_s, rotation=qs, gripper_open=True)],
        [SubGoal(S, "grasp the jar", offset=np.zeros(3), gripper_open=False),
         SubGoal(acting, "move to the lid", target=lid_c, rotation=qa0, gripper_open=True)],
        [SubGoal(acting, "grasp the lid", offset=np.zeros(3), gripper_open=False)],
        [SubGoal(acting, "turn the lid 140 degrees anticlockwise", offset=np.array([0, 0, 0.004]), rotation=qa1,
                 gripper_open=False)],
        [SubGoal(acting, "lift the lid 15cm", offset=np.array([0, 0, 0.15]), rotation=qa1, gripper_open=False)],
    ]


def hand_over_item(acting: str, scene) -> list[Phase]:
    """"Pick up the block with the acting arm and hand it over to the other arm."

    acting arm: top-down 10 cm above the block (fingers along a face: the top points' minimum-area
    rectangle), down to 2 cm below its top, close, lift 12 cm, carry it to the hand-over point
    (between the arms, its top 2 cm under the fingers). receiving arm: a side grasp approaching
    towards the centre, waits 16 cm out, moves in to the block's lower half, closes; then the
    acting arm opens and lifts away."""
    S = _other(acting)
    bc = scene.object_centre("cube", "block")
    btop = scene.object_top("cube", "block")
    H = max(btop, 0.02)
    yaw = scene.object_yaw("cube", "block")
    top = np.array([bc[0], bc[1], btop - 0.02])
    qa = down_quat(yaw)
    side = 1.0 if S == "left" else -1.0
    approach = np.array([0.0, -side, 0.0])
    low = HANDOVER_POINT - [0, 0, H / 2 - 0.022]
    qs = gripper_quat(approach, (1, 0, 0))
    hand_top = HANDOVER_POINT + [0, 0, H / 2 - 0.02]
    qa_h = down_quat(np.pi / 2)
    return [
        [SubGoal(acting, "move 10cm above the block", target=top + [0, 0, 0.10], rotation=qa, gripper_open=True,
                 plan=True, avoid=("cube",)),
         SubGoal(S, "wait 16cm beside the hand-over point", target=low - approach * 0.16, rotation=qs,
                 gripper_open=True, plan=True, avoid=("cube",))],
        [SubGoal(acting, "move to the block", target=top, rotation=qa, gripper_open=True)],
        [SubGoal(acting, "grasp the block", offset=np.zeros(3), gripper_open=False)],
        [SubGoal(acting, "lift the block 12cm", offset=np.array([0, 0, 0.12]), gripper_open=False)],
        [SubGoal(acting, "carry the block to the hand-over point", target=hand_top, rotation=qa_h,
                 gripper_open=False)],
        [SubGoal(S, "move to the block's lower half", target=low, rotation=qs, gripper_open=True)],
        [SubGoal(S, "grasp the block", offset=np.zeros(3), gripper_open=False)],
        [SubGoal(acting, "release the block", offset=np.zeros(3), gripper_open=True)],
        [SubGoal(acting, "move 10cm up", offset=np.array([0, 0, 0.10]), gripper_open=True)],
    ]


PROGRAMS = {"open_drawer": open_drawer, "put_item_in_drawer": put_item_in_drawer, "open_jar": open_jar,
            "hand_over_item": hand_over_item}


class ScriptedLMP(LanguageModelProgram):
    """The per-task programs above (what an LLM would have written for VoxPoser's prompts)."""
    name = "scripted"

    def program(self, task: str, acting_arm: str, scene) -> list[Phase]:
        if task not in PROGRAMS:
            raise KeyError(f"no language-model program for task {task!r}; known: {', '.join(PROGRAMS)}")
        return PROGRAMS[task](acting_arm, scene)

    @property
    def source(self) -> str:
        """``scripted:<sha1 of this module's programs, 10 hex>`` (names the exact program text)."""
        text = "".join(inspect.getsource(f) for f in PROGRAMS.values())
        return "scripted:" + hashlib.sha1(text.encode()).hexdigest()[:10]


def make_lmp(kind: str = "scripted", path: str | None = None) -> LanguageModelProgram:
    """``"scripted"``: :class:`ScriptedLMP`. Any other kind, or a ``path``, asks for a language
    model read from a local directory, which this project has no backend for: a clear error."""
    if path is not None:
        if not os.path.isdir(os.fspath(path)):
            raise LMPError(f"lmp_path: no language model directory at {path}")
        raise LMPError(f"lmp_path: {path} exists, but no language-model backend is built to run it "
                       "(only lmp: scripted is available)")
    if kind == "scripted":
        return ScriptedLMP()
    raise LMPError(f"lmp: unknown program source {kind!r}; known: scripted")
