"""The Runner API: the only thing the harness calls on a method.

A method subclasses ``Runner``, registers a name with ``@register``, and implements what it needs:

- ``config_cls``: its typed ``MethodConfig`` with ``smoke`` / ``cpu`` / ``paper`` profiles;
- ``policies``: the names of its separately trained policies (``()`` for none, ``("policy",)``
  for one, ``("acting", "stabilizing")`` for VoxAct-B, ``("left", "right")`` for Bimanual PerActs);
- ``train(datasets, out_dir, policy=None)`` -> ``{policy: [Checkpoint, ...]}`` saved at the
  method's interval (``policy`` trains just one of them, so the harness can run each as a stage);
- ``load({policy: path})`` -> ready to act;
- ``reset(env, obs, info)`` at an episode's start and ``act(obs)`` -> an action dict
  ``{"left": PoseAction | JointAction | None, "right": ...}`` or ``None`` to end the episode.
  ``env`` is a ``tasks.env.PolicyView`` (the task's name and language goals, the cameras, the
  keyframe budget, the stand-in channel for simulator detectors), ``obs`` a ``tasks.types.
  Observation`` (cameras and proprioception), ``info`` empty: no ground truth reaches a policy.
- ``replaced(env, obs)`` when the scene changed after ``reset`` chose the roles (the official Open
  Jar evaluation re-places the jar once the acting arm is chosen: ``tasks.env``): a runner derives
  again what it took from the first observation but keeps its roles. The default calls ``reset``
  again (right for a runner that chooses no roles).

``run_episode(env, seed)`` is the evaluation loop (Diffusion Policy's env-runner idea); a runner
may override it (the scripted expert does). An external method is named in a sweep as
``package.module:ClassName``.
"""
from __future__ import annotations

import importlib
import os
import time
from abc import ABC
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

from methods.checkpoint import Checkpoint
from methods.config import MethodConfig

REGISTRY: dict[str, type["Runner"]] = {}


@dataclass(frozen=True)
class EpisodeResult:
    """What one evaluation episode gives the harness (``Runner.run_episode``)."""
    seed: int
    acting_arm: str
    success: bool
    failure: str               # "success", a motion failure that ended it, or the first unmet condition
    steps: int                 # control steps
    keyframes: int = 0         # keyframe actions executed (0 for methods that do not act in keyframes)
    wall_s: float = 0.0

    def __post_init__(self):
        if self.success != (self.failure == "success"):
            raise ValueError(f"episode {self.seed}: success={self.success} but failure={self.failure!r}")

    def as_record(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BenchRow:
    """A row a method adds to ``harness bench`` (``Runner.bench_rows``). ``kind="train"``: the
    harness calls ``Runner.bench_train(**kwargs)`` of the method in a fresh process (so the peak
    memory is the row's own); ``kind="video"``: the video benchmark trains the method's smoke
    profile on one demo and evaluates it with and without videos, ``kwargs`` giving its
    ``image_size`` (and ``max_steps``)."""
    label: str
    kind: str = "train"                     # "train" | "video"
    kwargs: dict = field(default_factory=dict)
    paper_size: bool = False                # a paper-size model: left out by ``--quick``
    gpu: bool = False                       # also run on CUDA where there is a GPU (``device`` is passed)
    reference: str | None = None            # the label of the row whose figure is this one's same-run reference


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def register(cls: type["Runner"]) -> type["Runner"]:
    """Registers ``cls`` under ``cls.name``. A name another class holds is refused (two methods
    would otherwise share every record and row); the same class defined again (its module
    re-imported) replaces itself."""
    old = REGISTRY.get(cls.name)
    if old is not None and _qualified(old) != _qualified(cls):
        raise ValueError(f"register: method name {cls.name!r} is taken by {_qualified(old)}; "
                         f"give {_qualified(cls)} a name of its own")
    REGISTRY[cls.name] = cls
    return cls


def _import_builtin() -> None:
    """Imports every method of this project: ``methods.scripted`` and each package under
    ``methods/`` (a new method is a new package; nothing central lists it). ``perception`` is
    shared code, not a method."""
    import pkgutil

    import methods
    importlib.import_module("methods.scripted")
    for m in pkgutil.iter_modules(methods.__path__):
        if m.ispkg and m.name != "perception":
            importlib.import_module(f"methods.{m.name}")


def known_methods() -> list[str]:
    _import_builtin()
    return sorted(REGISTRY)


def get_runner(name: str) -> type["Runner"]:
    """A registered name, or ``package.module:ClassName`` for a method outside this project."""
    _import_builtin()
    if ":" in name:
        mod, _, attr = name.partition(":")
        try:
            cls = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise KeyError(f"cannot import method {name!r}: {e}") from None
        if not (isinstance(cls, type) and issubclass(cls, Runner)):
            raise KeyError(f"{name!r} is not a Runner subclass")
        return cls
    if name not in REGISTRY:
        raise KeyError(f"unknown method {name!r}; known: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name]


def train_log(out_dir: str, policy: str) -> str | None:
    """The CSV log a training wrote for ``policy`` in ``out_dir`` (``Runner.train_log_path``; a
    one-policy training made before that helper wrote ``train_log.csv``); None where there is none yet."""
    for path in (Runner.train_log_path(out_dir, policy), os.path.join(out_dir, "train_log.csv")):
        if os.path.isfile(path):
            return path
    return None


def logged_step(out_dir: str, policy: str) -> int | None:
    """The last step a training in ``out_dir`` has logged for ``policy`` (``train_log``); None
    where there is none yet. For progress lines; a runner logging otherwise shows none."""
    path = train_log(out_dir, policy)
    if path is None:
        return None
    try:
        with open(path, "rb") as f:
            f.seek(max(0, os.path.getsize(path) - 4096))
            lines = [ln for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return None
    try:
        return int(float(lines[-1].split(",")[0])) if lines else None
    except ValueError:                 # the header alone
        return None


class Runner(ABC):
    name: ClassVar[str] = "runner"
    #: how reports name the method (its row label); the name when not set
    label: ClassVar[str] = ""
    config_cls: ClassVar[type[MethodConfig]] = MethodConfig
    policies: ClassVar[tuple[str, ...]] = ()
    #: bumped when the runner's behaviour changes (training, rollout): part of every stage's cache key
    version: ClassVar[int] = 1
    #: set by ``reset``/``act`` to end the episode with the policy's own failure cause (e.g.
    #: VoxPoser's ``lmp_error``: a language model's program failed); ``run_episode`` clears it
    policy_failure: str | None = None
    #: the registered method whose measured stage rates (seconds a training step, an evaluation
    #: episode) stand in for this one's in cost estimates until its own are measured; set only
    #: where the network and batch are the same (an ablation preset), else None
    rates_of: ClassVar[str | None] = None
    #: whether ``train`` takes ``resume=True``: go on from the resume file a stopped training left
    #: in its folder (``methods/resume.py``), to the weights an uninterrupted one would reach. The
    #: harness asks for it where this is True, and retrains from step 0 where it is not
    resumable_training: ClassVar[bool] = False
    #: whether the training seed changes what the method does. None: exactly when it trains. A
    #: method that trains nothing and acts deterministically (VoxPoser) gives the same test result
    #: at every seed, so a sweep evaluates it once (at the grid's first seed), as the paper does;
    #: a stochastic training-free method sets this True to be evaluated at every seed
    seeded: ClassVar[bool | None] = None

    def __init_subclass__(cls, **kw):
        """A runner that can neither act nor run an episode itself is an error where it is defined
        (not an empty episode at evaluation time)."""
        super().__init_subclass__(**kw)
        if cls.act is Runner.act and cls.run_episode is Runner.run_episode:
            raise TypeError(f"{cls.__name__}: a Runner must implement act(obs) (or run_episode)")
        if "label" not in cls.__dict__ and "name" in cls.__dict__:
            cls.label = cls.name          # a subclass with its own name does not inherit its parent's label

    def __init__(self, config: MethodConfig | dict[str, Any] | None = None, profile: str = "smoke"):
        if isinstance(config, MethodConfig):
            self.config = config
        else:
            self.config = self.config_cls.from_profile(profile, **(config or {}))

    @classmethod
    def trains(cls) -> bool:
        """Whether the method has policies to train (reports and plans ask the runner)."""
        return bool(cls.policies)

    @classmethod
    def seed_matters(cls) -> bool:
        """Whether a sweep runs the method at each training seed of its grid (see ``seeded``)."""
        return cls.trains() if cls.seeded is None else bool(cls.seeded)

    @classmethod
    def implements(cls, hook: str) -> bool:
        """Whether the method defines ``hook`` (one of the optional hooks below: ``search_space``,
        ``load_policy``, ``keyframe_errors``, ``keyframe_ceiling``, ``bench_train``,
        ``voxel_grid``) rather than inheriting Runner's, which refuses."""
        owner = next(k for k in cls.__mro__ if hook in vars(k))
        return owner is not Runner

    def tags(self) -> dict:
        """What results must carry about this run beyond the method's name: ``stand_ins``,
        {component: code} for each component that stands in for the paper's (the codes of
        ``reports/standins.py``: detector sim_mask | sim_box | ground_truth, lmp scripted,
        text_encoder learned_embedding, image_backbone random_init; none here), so that stand-ins
        are named in every table they touch, and what else names the run (e.g. the detector)."""
        return {"stand_ins": {}}

    # ---------------------------------------------------------------- training
    def train(self, datasets: list[str], out_dir: str, policy: str | None = None,
              progress: bool = True) -> dict[str, list[Checkpoint]]:
        """Trains on the demo files ``datasets`` and saves checkpoints in ``out_dir``: each policy,
        or only ``policy``; returns {policy: its checkpoints, in step order}. A runner with
        ``resumable_training`` also takes ``resume: bool``."""
        return {}

    def load(self, checkpoints: dict[str, str] | None) -> None:
        """Loads ``{policy: checkpoint path}`` for every policy (nothing for a runner without)."""
        return None

    def load_policy(self, policy: str, path: str) -> None:
        """Loads one policy's checkpoint (the harness's per-policy diagnostics use it)."""
        raise NotImplementedError(f"{self.name} loads its policies only together (load)")

    # ---------------------------------------------------------------- what training leaves
    @staticmethod
    def checkpoint_path(out_dir: str, policy: str, step: int) -> str:
        """Where a training saves ``policy``'s checkpoint of ``step`` (through
        ``methods.checkpoint.save_checkpoint``: the harness reads its header and lists a training's
        checkpoints with ``methods.checkpoint.saved_checkpoints``)."""
        return os.path.join(out_dir, f"{policy}_step{step:07d}.safetensors")

    @staticmethod
    def train_log_path(out_dir: str, policy: str) -> str:
        """Where a training writes ``policy``'s CSV log (the first column the step, then the
        method's own columns): progress lines and ETAs read its last step, and the train record
        carries its columns."""
        return os.path.join(out_dir, f"{policy}_train_log.csv")

    # ---------------------------------------------------------------- tuning and diagnostics (optional)
    @staticmethod
    def search_space(trial) -> dict[str, Any]:
        """What ``harness tune`` varies: Optuna-style suggestions on ``trial``
        (``suggest_float``, ``suggest_int``, ``suggest_categorical``) returned as config overrides
        {field: value}. A method without one cannot be tuned."""
        raise NotImplementedError("this method declares no search_space(trial)")

    def keyframe_errors(self, policy: str, demos: list[str], progress: bool = True) -> dict:
        """``harness keyframe-error``: a loaded keyframe policy's errors on the expert's keyframes of
        ``demos`` (no rollout), as a summary dict (see ``methods/voxact_b/diagnose.py``)."""
        raise NotImplementedError(f"{self.name} predicts no keyframes")

    @classmethod
    def keyframe_ceiling(cls, dataset: str, profile: str = "paper", exact: bool = False, alpha: float | None = None,
                         merge_repeated_keyframes: bool = False) -> dict:
        """``harness oracle``: the ceiling of the method's action space, each demo of ``dataset``
        replayed with its own keyframes snapped as a perfect policy of this method would predict
        them (``exact``: not snapped). {"snapped_to": text, "voxel_size", "crop",
        "rotation_resolution", "per_episode": [...]}."""
        raise NotImplementedError(f"{cls.name} has no keyframe action space")

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        """The rows the method adds to ``harness bench train`` and ``bench video`` (none here)."""
        return []

    @classmethod
    def bench_train(cls, profile: str = "cpu", iterations: int | None = None, device: str = "cpu", **kw) -> dict:
        """One ``bench train`` row: {"iterations_per_s", "batch_size", "parameters", "peak_rss_mb",
        and any of "peak_cuda_mb", "chunk_latency_ms", "predict_latency_ms"}."""
        raise NotImplementedError(f"{cls.name} has no training benchmark")

    def voxel_bounds(self):
        """For videos: the ``methods.perception.SceneBounds`` of the voxel grid the method's next
        prediction is made over (VoxAct-B's crop), None for a method that acts on no voxel grid."""
        return None

    def voxel_grid(self, obs, bounds):
        """For videos: the grid (C, V, V, V) the method builds from ``obs``'s cameras over
        ``bounds`` (one ``voxel_bounds`` gave), recomputed after the episode."""
        raise NotImplementedError(f"{self.name} acts on no voxel grid")

    # ---------------------------------------------------------------- acting
    def reset(self, env, obs, info) -> None:
        return None

    def replaced(self, env, obs) -> None:
        """The object moved after ``reset`` (see the module doc); ``obs`` is the episode's start."""
        self.reset(env, obs, {})

    def act(self, obs) -> dict | None:
        """The next action dict, or None to end the episode (every acting runner implements it)."""
        raise NotImplementedError

    def run_episode(self, env, seed: int, acting_arm: str | None = None,
                    max_steps: int | None = None) -> EpisodeResult:
        """One evaluation episode. The result's ``failure`` is ``"success"``, a motion failure that
        ended the episode (``ik_failed``, ``plan_failed``, ``invalid_action``), or the task's
        first unmet success condition when the budget ran out or the policy stopped."""
        t0 = time.perf_counter()
        obs, _ = env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        self.policy_failure = None
        self.reset(env.policy_view(), obs, {})     # no ground truth reaches a policy
        if env.pending_replacement:                # official Open Jar evaluation: after the roles
            obs, _ = env.replace_after_roles()
            self.replaced(env.policy_view(), obs)
        steps = 0
        limit = max_steps or env.task.max_control_steps
        while steps < limit:
            action = self.act(obs)
            if action is None:
                break
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                break
        failure = self.policy_failure or env.failure or env.task.unmet() or "success"
        return EpisodeResult(seed=seed, acting_arm=env.task.acting_arm, success=failure == "success", failure=failure,
                             steps=int(env.scene.timestep), keyframes=int(env.keyframe_steps),
                             wall_s=time.perf_counter() - t0)
