"""VoxPoser's language-model programs written by a language model (``lmp: openai``).

The hierarchy of the official VoxPoser code as VoxAct-B ran it (``peract/voxposer``, its "VoxPoser
only" configuration): at an episode's start the **planner** LMP turns the language goal into
``composer("...")`` calls; each composer query is one phase, written when that phase starts, from
the scene perceived then (VoxPoser executes each composer call before the next is written). The
**composer** LMP's program calls ``parse_query_obj`` (an LMP whose programs call ``detect``), the
map LMPs ``get_affordance_map``, ``get_avoidance_map``, ``get_rotation_map``, ``get_gripper_map``,
``get_velocity_map`` (programs over ``map_size``^3 voxel maps), and ``execute``. Every program is
untrusted and runs in :mod:`methods.voxposer.sandbox`'s locked-down child process; the language
model is asked through the parent (:mod:`methods.voxposer.chat`, cached).

What ``execute(movable, affordance_map=..., ...)`` becomes here: one sub-goal of the moved arm
(``movable`` must be a hand: the official aliases ``left hand``, ``right hand``, ``gripper``, ...)
whose target is the centre of the affordance map's maximal voxels, whose rotation (the maps hold
``wxyz`` quaternions, as transforms3d's functions that the prompts use) and gripper value are the
maps' at the target (the official rule for a gripper change near the end of a path: the less
common gripper value within 3 voxels of the target wins), planned over the value maps
(:mod:`methods.voxposer.valuemap`) with the program's avoidance map added to the scene's obstacles.
Without an affordance map it is a move in place with the maps' rotation and gripper at the hand.
``reset_to_default_pose()`` returns the current arm to its pose at the episode's start.

Differences from the official interface, each because our executor or tasks differ: the velocity
map is computed and recorded but not applied (our executor moves at fixed speeds); an execute
whose movable is an object (object-centric pushing) ends the episode as ``lmp_error`` (none of the
four tasks' official prompts uses it); the official gripper rule measures the distance with a
per-axis norm (``axis=0``), here per voxel (what it means to do); the normal of an object other
than a drawer part is the world's up axis (the official one averages point-cloud normals, which
our fused detections do not carry), the drawers' and handles' is the cabinet's front normal.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from methods.perception.voxel import point_to_voxel_index, voxel_index_to_point
from methods.voxposer.chat import ChatEndpoint, ChatError, ResponseCache
from methods.voxposer.lmp import LanguageModelProgram, LMPError, SubGoal
from methods.voxposer.sandbox import SandboxError, decode_array, encode_array, run_in_child, run_program

__all__ = ["ChatLMP", "LMPRuntimeError", "LMP_SETTINGS", "TASK_OBJECTS", "Composer", "LMPInterface",
           "prompt_text", "PROMPTS"]

PROMPTS = Path(__file__).with_name("prompts")

#: the official LMPs' prompt files and sampling settings (voxposer_only_config.yaml): GPT-4,
#: temperature 0, 512 tokens, stop strings ``# Query: `` and ``objects =``; the planner and
#: parse_query_obj prompts get the ``objects = [...]`` context line
LMP_SETTINGS = {
    "planner": dict(prompt="planner_prompt_voxposer_only", context=True, stop=["# Query: ", "objects = "]),
    "composer": dict(prompt="composer_prompt_voxposer_only", context=False, stop=["# Query: ", "objects ="]),
    "parse_query_obj": dict(prompt="parse_query_obj_prompt_voxposer_only", context=True, stop=["# Query: ", "objects ="]),
    "get_affordance_map": dict(prompt="get_affordance_map_prompt_voxposer_only", context=False,
                               stop=["# Query: ", "objects ="]),
    "get_avoidance_map": dict(prompt="get_avoidance_map_prompt", context=False, stop=["# Query: ", "objects ="]),
    "get_velocity_map": dict(prompt="get_velocity_map_prompt", context=False, stop=["# Query: ", "objects ="]),
    "get_rotation_map": dict(prompt="get_rotation_map_prompt", context=False, stop=["# Query: ", "objects ="]),
    "get_gripper_map": dict(prompt="get_gripper_map_prompt_voxposer_only", context=False, stop=["# Query: ", "objects ="]),
}
MAP_LMPS = ("get_affordance_map", "get_avoidance_map", "get_velocity_map", "get_rotation_map", "get_gripper_map")

#: the official object names per task (task_object_names.json) -> what our perception reads:
#: ("entity", query, body) a detected object's points; ("handle", "bottom"|"top") a drawer handle;
#: ("cabinet",) the cabinet frame
TASK_OBJECTS = {
    "open_drawer": {"top drawer": ("cabinet",), "bottom drawer handle": ("handle", "bottom")},
    "put_item_in_drawer": {"top drawer handle": ("handle", "top"), "item": ("entity", "item", "item")},
    "open_jar": {"jar": ("entity", "jar", "jar"), "lid": ("entity", "lid", "lid")},
    "hand_over_item": {"cube": ("entity", "cube", "block")},
}
#: the official aliases (interfaces.py)
EE_ALIAS = ("ee", "endeffector", "end_effector", "end effector", "gripper", "hand", "left hand", "right hand")
TABLE_ALIAS = ("table", "desk", "workstation", "work_station", "work station", "workspace", "work_space", "work space")
#: the scene's obstacles every planned execute avoids (the official scene collision map, less the robot)
SCENE_ENTITIES = {"open_drawer": ("cabinet",), "put_item_in_drawer": ("cabinet", "item"),
                  "open_jar": ("jar", "lid"), "hand_over_item": ("cube",)}


class LMPRuntimeError(RuntimeError):
    """A language-model program failed at run time (refused, raised, timed out, the endpoint did
    not answer): the episode ends as ``lmp_error``."""


def prompt_text(name: str) -> str:
    return (PROMPTS / f"{LMP_SETTINGS[name]['prompt']}.txt").read_text()


def build_prompt(name: str, query: str, objects: list[str]) -> str:
    """The official LMP.build_prompt: the prompt, then the context line where the LMP takes it,
    then ``# Query: <query>.``."""
    prompt = prompt_text(name).replace("{variable_vars_imports}", "") + "\n"
    if LMP_SETTINGS[name]["context"]:
        prompt += f"\nobjects = {objects!r}"
    return prompt + f"\n# Query: {query}."


# ------------------------------------------------------------------ what the child's programs see
@dataclass
class _Thing:
    """An entity as the official ``detect`` returns it: voxel position and box, normal, name."""
    name: str
    position: np.ndarray
    aabb: np.ndarray
    normal: np.ndarray


def _wxyz(q_xyzw) -> np.ndarray:
    q = np.asarray(q_xyzw, float)
    return np.array([q[3], q[0], q[1], q[2]])


def _xyzw(q_wxyz) -> np.ndarray:
    q = np.asarray(q_wxyz, float).reshape(4)
    return np.array([q[1], q[2], q[3], q[0]])


def euler2quat(ai, aj=0.0, ak=0.0, axes: str = "sxyz") -> np.ndarray:
    """transforms3d's ``euler2quat`` with its default static axes ``sxyz`` (the prompts' only
    use): wxyz."""
    if axes != "sxyz":
        raise ValueError(f"euler2quat: axes {axes!r} (sxyz only)")
    return _wxyz(Rotation.from_euler("xyz", [ai, aj, ak]).as_quat())


def quat2euler(q, axes: str = "sxyz") -> tuple:
    if axes != "sxyz":
        raise ValueError(f"quat2euler: axes {axes!r} (sxyz only)")
    return tuple(float(a) for a in Rotation.from_quat(_xyzw(q)).as_euler("xyz"))


def qmult(q1, q2) -> np.ndarray:
    """The Hamilton product of two wxyz quaternions (transforms3d's ``qmult``)."""
    w1, x1, y1, z1 = np.asarray(q1, float).reshape(4)
    w2, x2, y2, z2 = np.asarray(q2, float).reshape(4)
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 + y1 * w2 + z1 * x2 - x1 * z2, w1 * z2 + z1 * w2 + x1 * y2 - y1 * x2])


def qinverse(q) -> np.ndarray:
    q = np.asarray(q, float).reshape(4)
    return np.array([q[0], -q[1], -q[2], -q[3]]) / float(q @ q)


def pointat2quat(vector) -> np.ndarray:
    """The official ``pointat2quat``: the rotation whose z axis is ``vector`` (its x axis as near
    the world's x as possible, else y), as wxyz."""
    up = np.asarray(vector, float).reshape(3)
    up = up / np.linalg.norm(up)
    ref = np.array([1.0, 0.0, 0.0]) if abs(up[0]) <= 0.99 else np.array([0.0, 1.0, 0.0])
    left = np.cross(up, ref)
    left /= np.linalg.norm(left)
    forward = np.cross(left, up)
    forward /= np.linalg.norm(forward)
    return _wxyz(Rotation.from_matrix(np.stack([forward, left, up], 1)).as_quat())


class LMPInterface:
    """The functions the programs call (the official ``LMP_interface``), over one perceived scene.

    ``entities``: official object name -> (world points (N, 3), normal (3,)); ``arms``: arm ->
    dict(position, quaternion (xyzw), open, home_position, home_quaternion); ``llm(name, query)``
    returns the code an LMP's language model wrote (the parent asks the endpoint)."""

    def __init__(self, entities: dict, arms: dict, bounds, V: int, acting: str, llm, objects: list[str]):
        self.entities, self.arms, self.bounds, self.V = entities, arms, bounds, int(V)
        self.res = np.asarray(bounds.resolution(self.V), float)
        self.current_arm = acting
        self.llm, self.objects = llm, list(objects)
        self.records: list[dict] = []
        self.composer_queries: list[str] = []

    # ---------------------------------------------------------------- helpers
    def voxel(self, p) -> np.ndarray:
        return point_to_voxel_index(np.asarray(p, float), self.bounds, self.V)

    def _arm_of(self, name: str) -> str:
        n = name.lower()
        return "left" if "left" in n else "right" if "right" in n else self.current_arm

    def _run_lmp(self, name: str, query: str, local: dict | None = None):
        code = self.llm(name, query)
        lv = run_program(code, self.api(), local)
        if "ret_val" not in lv:
            raise SandboxError(f"{name}: the program set no ret_val")
        return lv["ret_val"]

    def api(self) -> dict:
        fns = {"detect": self.detect, "parse_query_obj": self.parse_query_obj, "execute": self.execute,
               "reset_to_default_pose": self.reset_to_default_pose, "cm2index": self.cm2index,
               "index2cm": self.index2cm, "set_voxel_by_radius": self.set_voxel_by_radius,
               "pointat2quat": pointat2quat, "euler2quat": euler2quat, "quat2euler": quat2euler, "qmult": qmult,
               "qinverse": qinverse, "get_ee_pos": self.get_ee_pos, "composer": self.composer}
        for kind in ("affordance", "avoidance", "rotation", "velocity", "gripper"):
            fns[f"get_empty_{kind}_map"] = (lambda k=kind: self._empty(k))
        for name in MAP_LMPS:
            fns[name] = (lambda query, n=name: self._map_lmp(n, query))
        return fns

    # ---------------------------------------------------------------- the official functions
    def composer(self, query) -> None:
        self.composer_queries.append(str(query)[:500])

    def get_ee_pos(self, name) -> np.ndarray:
        return self.voxel(self.arms[self._arm_of(str(name))]["position"])

    def detect(self, name) -> _Thing:
        n = str(name).lower()
        if n in EE_ALIAS:
            arm = self._arm_of(n)
            self.current_arm = arm
            v = self.voxel(self.arms[arm]["position"])
            return _Thing(n, v, np.stack([v, v]), np.array([0.0, 0.0, 1.0]))
        if n in TABLE_ALIAS:
            lo, hi = np.asarray(self.bounds.lo, float), np.asarray(self.bounds.hi, float)
            lo, hi = lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)
            lo[2] = hi[2] = 0.0
            return _Thing(n, self.voxel((lo + hi) / 2), np.stack([self.voxel(lo), self.voxel(hi)]),
                          np.array([0.0, 0.0, 1.0]))
        if n not in self.entities:
            raise SandboxError(f"detect: no object {name!r} in this scene (objects: {self.objects})")
        pts, normal = self.entities[n]
        if len(pts) == 0:
            raise SandboxError(f"detect: {name!r} was not seen")
        return _Thing(n, self.voxel(pts.mean(0)), np.stack([self.voxel(pts.min(0)), self.voxel(pts.max(0))]),
                      np.asarray(normal, float))

    def parse_query_obj(self, query):
        return self._run_lmp("parse_query_obj", str(query))

    def _map_lmp(self, name: str, query: str):
        def evaluate():
            return self._run_lmp(name, str(query))
        return evaluate

    def cm2index(self, cm, direction):
        if isinstance(direction, str):
            axis = {"x": 0, "y": 1, "z": 2}.get(direction)
            if axis is None:
                raise ValueError(f"cm2index: direction {direction!r}")
            return int(float(cm) / (self.res[axis] * 100))
        d = np.asarray(direction, float).reshape(3)
        d = d / np.linalg.norm(d)
        return np.array([self.cm2index(cm * d[i], "xyz"[i]) for i in range(3)])

    def index2cm(self, index, direction=None):
        if direction is None:
            return index * float(np.mean(self.res)) * 100
        return index * self.res[{"x": 0, "y": 1, "z": 2}[direction]] * 100

    def set_voxel_by_radius(self, voxel_map, voxel_xyz, radius_cm=0, value=1):
        x, y, z = (int(v) for v in np.asarray(voxel_xyz).reshape(3))
        voxel_map[x, y, z] = value
        if radius_cm > 0:
            r = [self.cm2index(radius_cm, a) for a in "xyz"]
            lo = [max(0, c - ri) for c, ri in zip((x, y, z), r)]
            hi = [min(self.V, c + ri + 1) for c, ri in zip((x, y, z), r)]
            voxel_map[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = value
        return voxel_map

    def _empty(self, kind: str) -> np.ndarray:
        V, arm = self.V, self.arms[self.current_arm]
        if kind in ("affordance", "avoidance"):
            return np.zeros((V, V, V))
        if kind == "velocity":
            return np.ones((V, V, V))
        if kind == "gripper":
            return np.ones((V, V, V)) * (1.0 if arm["open"] else 0.0)
        m = np.empty((V, V, V, 4))
        m[:] = _wxyz(arm["quaternion"])
        return m

    def reset_to_default_pose(self) -> None:
        arm = self.arms[self.current_arm]
        self.records.append({"arm": self.current_arm, "home": True, "target": list(map(float, arm["home_position"])),
                             "rotation": list(map(float, arm["home_quaternion"]))})

    def execute(self, movable, affordance_map=None, avoidance_map=None, rotation_map=None, velocity_map=None,
                gripper_map=None) -> None:
        if not isinstance(movable, _Thing):
            raise SandboxError("execute: movable is not a detected entity")
        if movable.name not in EE_ALIAS:
            raise SandboxError(f"execute: object-centric motion ({movable.name!r} as the movable) is not supported")
        arm = self._arm_of(movable.name)
        self.current_arm = arm

        def ev(m, kind):
            m = m() if callable(m) else m
            if m is None:
                return None
            a = np.asarray(m, float)
            want = (self.V,) * 3 + ((4,) if kind == "rotation" else ())
            if a.shape != want:
                raise SandboxError(f"execute: the {kind} map has shape {a.shape}, not {want}")
            return a

        aff, avo, rot, vel, grip = (ev(affordance_map, "affordance"), ev(avoidance_map, "avoidance"),
                                    ev(rotation_map, "rotation"), ev(velocity_map, "velocity"),
                                    ev(gripper_map, "gripper"))
        rec = {"arm": arm, "home": False}
        if aff is not None:
            if not np.any(aff > 0):
                raise SandboxError("execute: the affordance map is empty")
            at = np.argwhere(aff == aff.max())
            ijk = np.round(at.mean(0)).astype(int)
            rec["target"] = [float(v) for v in voxel_index_to_point(at.mean(0), self.bounds, self.V)]
        else:
            ijk = self.voxel(self.arms[arm]["position"])
            rec["target"] = None
        i, j, k = (int(v) for v in ijk)
        if rot is not None:
            q = rot[i, j, k]
            if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
                raise SandboxError("execute: the rotation map holds no rotation at the target")
            rec["rotation"] = [float(v) for v in _xyzw(q / np.linalg.norm(q))]
        if grip is not None:
            g = float(grip[i, j, k])
            if aff is not None and not (np.all(grip == 1) or np.all(grip == 0)):
                rare = 1.0 if np.sum(grip == 1) < np.sum(grip == 0) else 0.0
                idx = np.argwhere(grip == rare)
                if len(idx) and float(np.min(np.linalg.norm(idx - ijk[None], axis=1))) <= 3:
                    g = rare
            rec["gripper_open"] = bool(g >= 0.5)
        if vel is not None:
            rec["velocity"] = float(vel[i, j, k])
        if avo is not None and np.any(avo > 0):
            rec["avoidance"] = encode_array(np.clip(avo, 0, 1).astype(np.float32))
        self.records.append(rec)


# ------------------------------------------------------------------ the parent's side
def _entity_table(task: str, scene) -> dict:
    """Official object name -> (world points, normal) from the perceived scene (computed in the
    parent, so that the child only looks things up)."""
    out = {}
    for name, how in TASK_OBJECTS[task].items():
        if how[0] == "entity":
            pts, normal = scene.detect(how[1], how[2]).points, np.array([0.0, 0.0, 1.0])
        elif how[0] == "cabinet":
            pts, normal = scene.cabinet().points, scene.front_normal()
        else:
            cl = scene.handle_clusters()
            c = (cl[0] if how[1] == "bottom" else cl[-1]) if cl else None
            h = scene.handle(how[1])
            pts = np.asarray(c, float) if c is not None and len(c) else h[None]
            pts = pts - pts.mean(0) + h          # centred on the handle's bar
            normal = scene.front_normal()
        out[name] = (np.asarray(pts, float), np.asarray(normal, float))
    return out


def _arm_table(obs, home: dict) -> dict:
    arms = {}
    for a in ("left", "right"):
        st = obs.arms[a]
        arms[a] = {"position": np.asarray(st.gripper_pose[:3], float), "quaternion": np.asarray(st.gripper_pose[3:], float),
                   "open": float(st.gripper_open) >= 0.5, "home_position": home[a][0], "home_quaternion": home[a][1]}
    return arms


@dataclass
class Composer:
    """A deferred phase: one composer query, written and run when its phase starts."""
    lmp: "ChatLMP"
    query: str
    acting: str
    task: str

    def __call__(self, scene) -> list[list[SubGoal]]:
        return self.lmp.compose(self)


@dataclass
class ChatLMP(LanguageModelProgram):
    """The programs from an OpenAI-compatible chat endpoint, run in the sandbox."""
    endpoint: ChatEndpoint = None
    time_s: float = 20.0
    memory_mb: float = 1024.0
    name: str = "openai"
    log: list = field(default_factory=list)

    def __post_init__(self):
        self._scene = None
        self._obs = None
        self._home = None
        self.bounds, self.V = None, None

    @property
    def source(self) -> str:
        """``openai:<model>:<sha1 of the prompts, 10 hex>``."""
        h = hashlib.sha1()
        for name in sorted(LMP_SETTINGS):
            h.update(prompt_text(name).encode())
        return f"openai:{self.endpoint.model}:{h.hexdigest()[:10]}"

    def bind(self, bounds, V: int) -> None:
        self.bounds, self.V = bounds, int(V)

    def observe(self, scene, obs, start: bool = False) -> None:
        """The scene and observation the next program runs on (the runner calls it; ``start``: the
        episode's first, whose arm poses are the default pose)."""
        self._scene, self._obs = scene, obs
        if start:
            self.log = []
            self._home = {a: (np.asarray(obs.arms[a].gripper_pose[:3], float), np.asarray(obs.arms[a].gripper_pose[3:], float))
                          for a in ("left", "right")}

    def _ask(self, name: str, query: str, objects: list[str]) -> str:
        try:
            code = self.endpoint.complete(build_prompt(name, query, objects), stop=LMP_SETTINGS[name]["stop"],
                                          temperature=0.0, max_tokens=512)
        except ChatError as e:
            raise SandboxError(f"{name}: the endpoint did not answer ({e})") from None
        self.log.append({"lmp": name, "query": query[:200], "code": code[:2000]})
        return code

    def _run(self, task: str, acting: str, top_name: str, top_query: str) -> dict:
        objects = list(TASK_OBJECTS[task])
        entities = _entity_table(task, self._scene)
        arms = _arm_table(self._obs, self._home)
        try:
            code = self._ask(top_name, top_query, objects)
        except SandboxError as e:
            raise LMPRuntimeError(str(e)) from None
        bounds, V = self.bounds, self.V

        def work(request):
            def llm(name, query):
                reply = request({"lmp": name, "query": str(query)[:500]})
                return str(reply.get("code", ""))
            api = LMPInterface(entities, arms, bounds, V, acting, llm, objects)
            run_program(code, api.api())
            return {"composer": api.composer_queries, "records": api.records}

        def on_request(msg):
            name = msg.get("lmp")
            if name not in LMP_SETTINGS or name in ("planner", "composer"):
                raise SandboxError(f"no LMP {name!r} to call")
            return {"code": self._ask(name, str(msg.get("query", ""))[:500], objects)}

        try:
            out = run_in_child(work, time_s=self.time_s, memory_mb=self.memory_mb, on_request=on_request)
        except SandboxError as e:
            raise LMPRuntimeError(f"{top_name}: {e}") from None
        if not isinstance(out, dict):
            raise LMPRuntimeError(f"{top_name}: malformed result")
        return out

    def program(self, task: str, acting_arm: str, scene, goal: str | None = None) -> list:
        """The planner's composer queries, each a deferred phase."""
        if task not in TASK_OBJECTS:
            raise KeyError(f"no objects for task {task!r}; known: {', '.join(TASK_OBJECTS)}")
        if goal is None:
            raise LMPError("lmp: openai needs the episode's language goal")
        if self._obs is None:
            raise LMPError("ChatLMP.observe() was not called before program()")
        out = self._run(task, acting_arm, "planner", goal)
        queries = [str(q) for q in out.get("composer", []) if isinstance(q, str)]
        if not queries:
            raise LMPRuntimeError("planner: the program called composer() no times")
        return [Composer(self, q, acting_arm, task) for q in queries]

    def compose(self, c: Composer) -> list[list[SubGoal]]:
        out = self._run(c.task, c.acting, "composer", c.query)
        phases = []
        avoid = SCENE_ENTITIES[c.task]
        for rec in out.get("records", []):
            if not isinstance(rec, dict) or rec.get("arm") not in ("left", "right"):
                raise LMPRuntimeError("composer: malformed execute record")
            av = decode_array(rec["avoidance"], max_elements=self.V ** 3) if rec.get("avoidance") else None
            if av is not None and av.shape != (self.V,) * 3:
                raise LMPRuntimeError("composer: avoidance map of the wrong shape")
            tgt = rec.get("target")
            rot = rec.get("rotation")
            grip = rec.get("gripper_open")
            kw = dict(rotation=np.asarray(rot, float) if rot is not None else None,
                      gripper_open=bool(grip) if grip is not None else None)
            if tgt is None:
                sg = SubGoal(rec["arm"], c.query, offset=np.zeros(3), **kw)
            else:
                t = np.asarray(tgt, float)
                if t.shape != (3,) or not np.all(np.isfinite(t)):
                    raise LMPRuntimeError("composer: malformed target")
                sg = SubGoal(rec["arm"], c.query, target=t, plan=True, avoid=avoid, avoidance=av, **kw)
            phases.append([sg])
        return phases


def make_chat_lmp(base_url: str | None, model: str | None, api_key_env: str, cache_dir: str | None,
                  time_s: float, memory_mb: float) -> ChatLMP:
    base_url = base_url or os.environ.get("OPENAI_BASE_URL")
    model = model or os.environ.get("VOXPOSER_LMP_MODEL")
    if not base_url:
        raise LMPError("lmp_base_url: lmp: openai needs the endpoint's URL (or OPENAI_BASE_URL)")
    if not model:
        raise LMPError("lmp_model: lmp: openai needs the model's name (or VOXPOSER_LMP_MODEL)")
    cache = ResponseCache(cache_dir or os.environ.get("HARNESS_LMP_CACHE") or ".cache/voxposer_lmp")
    return ChatLMP(endpoint=ChatEndpoint(base_url, model, api_key_env=api_key_env, cache=cache), time_s=time_s,
                   memory_mb=memory_mb)
