"""Sweep specifications: YAML -> typed, validated models.

A sweep file holds a grid (tasks x methods x demo counts x seeds x variations, with per-method
options and option sweeps such as alpha), exclusions, the evaluation protocol, the checkpoint
selection strategy, resources per stage and per-profile overrides. Everything is validated
before anything runs; an error names the YAML path of what is wrong::

    grid.methods[2].name: unknown method 'vox_act'; known: act, bimanual_peracts, ...

Order of application: the file, then its ``profiles.<profile>`` overrides, then ``key=value``
overrides from the command line (dotted paths, list items by index: ``grid.methods.0.options.x=1``;
values are parsed as YAML, so ``grid.seeds=[0,1]`` is a list).

Methods: a registered runner name or ``package.module:ClassName`` (a runner outside this project).
Anything else is an error.

A method's options may come from a tuning study (``harness tune``): ``{name: act, options_from:
runs/tune_act/best.yaml}`` takes the best trial's options, under the entry's own ``options`` (and
its ``sweep`` axes). The file is read once, when the spec is validated: what it gave is kept in the
entry's ``tuned`` (the study, its best value, the options), so the run folder's resolved spec
says which study the values came from and stays the same when the file later changes.
"""
from __future__ import annotations

import copy
import os
import re
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from harness.cli.errors import InputError
from reports.schema import TABLE_IDS  # noqa: F401  (the report tables a results row may feed)

PROFILES = ("smoke", "cpu", "paper")
STRATEGIES = ("auto", "coordinate", "latest", "full_grid", "best")
NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Variation(Strict):
    """Variation knobs of a cell's data and evaluation (the report's ``variant`` is ``name``)."""
    name: str = ""
    fas: bool = False                 # fixed roles: right acting, left stabilizing
    nsv: bool = False                 # no size variation
    appearance: str | None = None     # a task appearance, or "random"
    cameras: list[str] = Field(default_factory=lambda: ["front", "left_wrist", "right_wrist"])
    sim: str | None = None            # train and validate on this simulator only (default: each of grid.sims)
    test_sim: str | None = None       # test on this simulator (default: the one the cell trains on)
    table: str | None = None          # report table override for this variation


class MethodEntry(Strict):
    name: str
    label: str | None = None          # the method key in reports (default: name)
    options: dict[str, Any] = Field(default_factory=dict)         # the method config's fields
    options_from: str | None = None   # a tune study's best.yaml: its options, under ``options``
    tuned: dict[str, Any] | None = None   # filled from options_from: {study, value, options, ...}
    sweep: dict[str, list[Any]] = Field(default_factory=dict)     # option -> values (a grid axis)
    demos: list[int] | None = None    # restrict this method to these demo counts
    tasks: list[str | list[str]] | None = None   # restrict / replace the task list
    selection: Literal["auto", "coordinate", "latest", "full_grid", "best"] | None = None
    table: str | None = None


class Grid(Strict):
    tasks: list[str | list[str]]      # a list item is a task group: one policy for all, tested per task
    methods: list[MethodEntry]
    demos: list[int] = Field(default_factory=lambda: [10])
    seeds: list[int] = Field(default_factory=lambda: [0])
    variations: list[Variation] = Field(default_factory=lambda: [Variation()])
    sims: list[str] | None = None     # simulator axis: demos, training and validation on each (default: [spec.sim])


class Exclusion(Strict):
    method: str | None = None         # a method label or name
    task: str | None = None
    demos: int | None = None
    seed: int | None = None
    variation: str | None = None


class Evaluation(Strict):
    val_episodes: int = Field(25, ge=0)
    test_episodes: int = Field(25, ge=1)
    val_seed: int | None = None       # base of the val seed stream (default 43)
    test_seed: int | None = None      # base of the test seed stream (default 88)
    demo_seed: int | None = None      # base of the training demos' seed stream (default 0)
    image_size: int = Field(128, ge=8)   # cameras' resolution; a config with an image_size field uses its own
    max_steps: int | None = Field(None, ge=1)   # cap on policy steps per episode (default: the task's horizon)
    # episodes per Ray stage: a longer evaluation (test or validation) runs as near-equal contiguous
    # shards of the episode seeds, merged into one record (0: one stage per evaluation)
    shard_episodes: int = Field(5, ge=0, strict=True)
    # MP4s of this many test episodes per cell and task, failures first (harness/evaluation/video.py), under RUN/videos/
    videos: int = Field(0, ge=0, strict=True)
    # a video frame every this many control steps (2: 10 frames a second of the 20 Hz control)
    video_every: int = Field(2, ge=1, strict=True)


class Selection(Strict):
    strategy: Literal["auto", "coordinate", "latest", "full_grid", "best"] = "auto"


class Resource(Strict):
    cpus: float = Field(1.0, ge=0)
    gpus: float = Field(0.0, ge=0)
    memory_gb: float | None = Field(None, gt=0)


class Resources(Strict):
    demos: Resource = Field(default_factory=Resource)
    train: Resource = Field(default_factory=Resource)
    select: Resource = Field(default_factory=Resource)
    test: Resource = Field(default_factory=Resource)


class Spec(Strict):
    name: str
    description: str = ""
    profile: Literal["smoke", "cpu", "paper"] = "smoke"
    sim: str = "pybullet"             # the simulator backend (grid.sims makes it an axis)
    table: str = "sim-results"
    grid: Grid
    exclude: list[Exclusion] = Field(default_factory=list)
    evaluation: Evaluation = Field(default_factory=Evaluation)
    selection: Selection = Field(default_factory=Selection)
    resources: Resources = Field(default_factory=Resources)
    retries: int = Field(2, ge=0)     # re-runs of a stage whose worker died
    output: str | None = None         # default runs/<name>

    def out_dir(self, root: str = ".") -> str:
        return os.path.join(root, self.output) if self.output and not os.path.isabs(self.output) else \
            (self.output or os.path.join(root, "runs", self.name))


# ------------------------------------------------------------------ paths and merging
def fmt_path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _known_keys(loc, root: type[BaseModel] | None = None) -> list[str] | None:
    """The keys allowed at ``loc`` of model ``root`` (default :class:`Spec`), for 'unknown key' messages."""
    import typing
    cls: Any = root or Spec
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or part not in cls.model_fields:
            return None
        ann = cls.model_fields[part].annotation
        while typing.get_origin(ann) in (list, typing.Union, type(int | None)):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            ann = args[0] if args else None
        cls = ann
    if isinstance(cls, type) and issubclass(cls, BaseModel):
        return list(cls.model_fields)
    return None


def _expand_dotted(d: dict) -> dict:
    out: dict = {}
    for k, v in d.items():
        v = _expand_dotted(v) if isinstance(v, dict) else v
        if isinstance(k, str) and "." in k:
            head, _, rest = k.partition(".")
            out = deep_merge(out, {head: _expand_dotted({rest: v})})
        else:
            out = deep_merge(out, {k: v})
    return out


def deep_merge(base: Any, over: Any) -> Any:
    """Dicts merge key by key; anything else (lists included) is replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = deep_merge(base[k], v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(over)


def set_path(doc: dict, dotted: str, value: Any, where: str) -> None:
    """Sets ``a.b.0.c`` in ``doc``; list items by index; missing dict keys are created."""
    parts = dotted.split(".")
    if not all(parts):
        raise InputError(f"{where}: {dotted!r} is not a dotted path")
    cur: Any = doc
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(cur, list):
            if not p.isdigit() or int(p) >= len(cur):
                raise InputError(f"{where}: {'.'.join(parts[:i]) or '(top)'} has no item {p!r} "
                                 f"(a list of {len(cur)})")
            if last:
                cur[int(p)] = value
            else:
                cur = cur[int(p)]
        elif isinstance(cur, dict):
            if last:
                cur[p] = value
            else:
                if not isinstance(cur.get(p), (dict, list)):
                    cur[p] = {}
                cur = cur[p]
        else:
            raise InputError(f"{where}: {'.'.join(parts[:i])} is a value, not a mapping")


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise InputError(f"override {text!r}: expected key=value (e.g. evaluation.test_episodes=5)")
    key, _, raw = text.partition("=")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


# ------------------------------------------------------------------ loading
def read_yaml(path: str, kind: str = "sweep") -> dict:
    if not os.path.isfile(path):
        raise InputError(f"{path}: {kind} file not found")
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise InputError(f"{path}:{where} not valid YAML ({getattr(e, 'problem', None) or e})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: a {kind} file is a mapping (name, ...), got {type(doc).__name__}")
    return doc


def resolve_doc(doc: dict, profile: str | None = None, overrides: list[str] = ()) -> tuple[dict, dict]:
    """The document after profile and command-line overrides, and where each override came from
    (``{"grid.demos": "profiles.smoke"}``) so errors can point at the line the user wrote."""
    doc = copy.deepcopy(doc)
    profiles = doc.pop("profiles", {}) or {}
    if not isinstance(profiles, dict):
        raise InputError("profiles: expected a mapping of profile name -> overrides")
    for p in profiles:
        if p not in PROFILES:
            raise InputError(f"profiles.{p}: unknown profile {p!r}; known: {', '.join(PROFILES)}")
        if not isinstance(profiles[p] or {}, dict):
            raise InputError(f"profiles.{p}: expected a mapping of overrides")
    prof = profile or doc.get("profile") or "smoke"
    if prof not in PROFILES:
        raise InputError(f"profile: unknown profile {prof!r}; known: {', '.join(PROFILES)}")
    doc["profile"] = prof
    origin: dict[str, str] = {}
    over = _expand_dotted(profiles.get(prof) or {})
    _origins(over, "", f"profiles.{prof}.", origin)
    doc = deep_merge(doc, over)
    for text in overrides:
        key, value = parse_override(text)
        set_path(doc, key, value, f"override {text!r}")
        origin[key] = "command line: "
    return doc, origin


def _origins(d: dict, prefix: str, src: str, out: dict) -> None:
    for k, v in d.items():
        key = f"{prefix}{k}"
        out[key] = src
        if isinstance(v, dict):
            _origins(v, key + ".", src, out)


def origin_of(path: str, origin: dict) -> str:
    dotted = re.sub(r"\[(\d+)\]", r".\1", path)
    best = ""
    for k, src in origin.items():
        if (dotted == k or dotted.startswith(k + ".")) and len(k) > len(best):
            best = k
    return origin[best] if best else ""


def load_spec(path: str, profile: str | None = None, overrides: list[str] = ()) -> Spec:
    """Reads, overrides, validates (structure and meaning). Raises InputError with one line."""
    doc, origin = resolve_doc(read_yaml(path), profile, overrides)
    return validate_doc(doc, origin)


def validate_doc(doc: dict, origin: dict | None = None) -> Spec:
    origin = origin or {}
    try:
        spec = Spec.model_validate(doc)
    except ValidationError as e:
        raise InputError(validation_message(e, origin)) from None
    try:
        resolve_options_from(spec)
        check_meaning(spec)
    except InputError as e:
        path = str(e).split(":", 1)[0]
        src = origin_of(path, origin)
        raise InputError(f"{src}{e}") from None
    return spec


def validation_message(e: ValidationError, origin: dict, root: type[BaseModel] | None = None) -> str:
    """A pydantic error of model ``root`` (default :class:`Spec`) as one line naming the path."""
    err = e.errors()[0]
    loc = [p for p in err["loc"] if isinstance(p, int) or re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", str(p))
           and not (str(p) in ("str", "int", "list", "dict", "float", "bool", "literal_error"))]
    path = fmt_path(loc)
    if err["type"] == "extra_forbidden":
        known = _known_keys(loc[:-1], root)
        msg = f"unknown key {loc[-1]!r}" + (f"; known: {', '.join(known)}" if known else "")
    elif err["type"] == "missing":
        msg = "required key is missing"
    else:
        msg = f"{err['msg']}, got {err.get('input')!r}"
    return f"{origin_of(path, origin)}{path}: {msg}"


def resolve_options_from(spec: Spec) -> None:
    """Each method entry's ``options_from`` (a tune study's best.yaml) read into ``tuned`` (once:
    an entry that has ``tuned`` keeps it) and merged under its ``options``; a ``sweep`` axis wins."""
    for i, m in enumerate(spec.grid.methods):
        where = f"grid.methods[{i}]"
        if m.tuned is None and m.options_from is None:
            continue
        if m.tuned is None:
            m.tuned = read_best(m.options_from, f"{where}.options_from", m.name)
        tuned = m.tuned.get("options")
        if not isinstance(tuned, dict):
            raise InputError(f"{where}.tuned.options: expected a mapping of the method's options")
        m.options = {**{k: v for k, v in tuned.items() if k not in m.sweep}, **m.options}


def read_best(path: str, where: str, method: str) -> dict:
    """A tune study's best.yaml (harness/tune/ writes it): {study, method, value, options, ...}."""
    if not os.path.isfile(path):
        raise InputError(f"{where}: no such file {path!r} (python -m harness tune writes it)")
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"{where}: {path!r} is not readable YAML ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("options"), dict) or "method" not in doc:
        raise InputError(f"{where}: {path!r} is not a tune study's best.yaml (no method and options)")
    if doc["method"] != method:
        raise InputError(f"{where}: {path!r} holds options tuned for {doc['method']!r}, not {method!r}")
    return {"file": path, **{k: doc[k] for k in ("study", "tune_file", "profile", "value", "trial", "trials")
                             if k in doc}, "options": doc["options"]}


# ------------------------------------------------------------------ meaning
def method_status(name: str) -> tuple[str, type | None, str]:
    """("available", cls, "") | ("unknown", None, message)."""
    from methods.runner import get_runner
    try:
        return "available", get_runner(name), ""
    except KeyError as e:
        return "unknown", None, e.args[0]


def option_combos(m: MethodEntry) -> list[dict]:
    import itertools
    keys = list(m.sweep)
    if not keys:
        return [{}]
    return [dict(zip(keys, vals)) for vals in itertools.product(*(m.sweep[k] for k in keys))]


def sim_axis(spec: Spec) -> list[str]:
    """The simulators a sweep's cells train (and validate) on."""
    return list(spec.grid.sims) if spec.grid.sims else [spec.sim]


def variation_dict(v: Variation, sim: str) -> dict:
    """What a cell's stages need of its variation: the data knobs and the simulators."""
    return {"fas": v.fas, "nsv": v.nsv, "appearance": v.appearance, "cameras": list(v.cameras),
            "sim": sim, "test_sim": v.test_sim or sim}


def check_meaning(spec: Spec) -> None:
    from methods.config import ConfigError
    from tasks.registry import TASK_NAMES, get_task
    from tasks.scene import CAMERA_NAMES
    from tasks.sim import BACKENDS

    if not NAME_RE.match(spec.name):
        raise InputError(f"name: {spec.name!r} may hold only letters, digits, '_', '-', '.'")
    if spec.sim not in BACKENDS:
        raise InputError(f"sim: unknown simulator {spec.sim!r}; known: {', '.join(BACKENDS)}")
    if spec.grid.sims is not None:
        if not spec.grid.sims or len(set(spec.grid.sims)) != len(spec.grid.sims):
            raise InputError(f"grid.sims: at least one simulator, none repeated; got {spec.grid.sims}")
        for i, s in enumerate(spec.grid.sims):
            if s not in BACKENDS:
                raise InputError(f"grid.sims[{i}]: unknown simulator {s!r}; known: {', '.join(BACKENDS)}")
    if spec.table not in TABLE_IDS:
        raise InputError(f"table: unknown table {spec.table!r}; known: {', '.join(TABLE_IDS)}")

    def check_tasks(tasks, where):
        if not tasks:
            raise InputError(f"{where}: at least one task is needed")
        for i, t in enumerate(tasks):
            group = [t] if isinstance(t, str) else t
            if not group:
                raise InputError(f"{where}[{i}]: an empty task group")
            for j, name in enumerate(group):
                if name not in TASK_NAMES:
                    sub = f"[{i}]" if isinstance(t, str) else f"[{i}][{j}]"
                    raise InputError(f"{where}{sub}: unknown task {name!r}; known: {', '.join(TASK_NAMES)}")

    g = spec.grid
    check_tasks(g.tasks, "grid.tasks")
    for field in ("demos", "seeds"):
        vals = getattr(g, field)
        if not vals:
            raise InputError(f"grid.{field}: at least one value is needed")
        if len(set(vals)) != len(vals):
            raise InputError(f"grid.{field}: repeated values {vals}")
    for i, d in enumerate(g.demos):
        if d <= 0:
            raise InputError(f"grid.demos[{i}]: demo counts are positive, got {d}")
    if not g.methods:
        raise InputError("grid.methods: at least one method is needed")
    names = []
    for i, v in enumerate(g.variations):
        where = f"grid.variations[{i}]"
        if v.name in names:
            raise InputError(f"{where}.name: variation {v.name!r} is listed twice")
        names.append(v.name)
        if not v.cameras:
            raise InputError(f"{where}.cameras: at least one camera is needed")
        for j, c in enumerate(v.cameras):
            if c not in CAMERA_NAMES:
                raise InputError(f"{where}.cameras[{j}]: unknown camera {c!r}; known: {', '.join(CAMERA_NAMES)}")
        if v.table is not None and v.table not in TABLE_IDS:
            raise InputError(f"{where}.table: unknown table {v.table!r}; known: {', '.join(TABLE_IDS)}")
        if v.sim is not None and v.sim not in BACKENDS:
            raise InputError(f"{where}.sim: unknown simulator {v.sim!r}; known: {', '.join(BACKENDS)}")
        if v.test_sim is not None and v.test_sim not in BACKENDS:
            raise InputError(f"{where}.test_sim: unknown simulator {v.test_sim!r}; known: {', '.join(BACKENDS)}")
        if v.appearance not in (None, "random"):
            for t in _all_tasks(g.tasks):
                apps = get_task(t).appearances
                if v.appearance not in apps:
                    raise InputError(f"{where}.appearance: {v.appearance!r} is not an appearance of {t}; "
                                     f"known: {', '.join(apps)}, random")
        if v.appearance is not None:
            for t in _all_tasks(g.tasks):
                if get_task(t).appearance_is_colour:     # sweeps run the official colours
                    raise InputError(f"{where}.appearance: {t}'s appearances are its object's colour, which the "
                                     f"official colours draw per episode")
    labels = set()
    for i, m in enumerate(g.methods):
        where = f"grid.methods[{i}]"
        status, cls, msg = method_status(m.name)
        if status == "unknown":
            raise InputError(f"{where}.name: {msg}")
        labels.add(m.label or m.name)
        labels.add(m.name)
        if m.tasks is not None:
            check_tasks(m.tasks, f"{where}.tasks")
        if m.demos is not None:
            for j, d in enumerate(m.demos):
                if d <= 0:
                    raise InputError(f"{where}.demos[{j}]: demo counts are positive, got {d}")
        if m.table is not None and m.table not in TABLE_IDS:
            raise InputError(f"{where}.table: unknown table {m.table!r}; known: {', '.join(TABLE_IDS)}")
        for k, vals in m.sweep.items():
            if not vals:
                raise InputError(f"{where}.sweep.{k}: at least one value is needed")
            if k in m.options:
                raise InputError(f"{where}.sweep.{k}: also set in options; pick one")
        if cls is None:
            continue
        from harness.sweep.resolve import resolve_config
        policies: tuple = ()
        for combo in option_combos(m):
            for v in g.variations:
                var = variation_dict(v, v.sim or sim_axis(spec)[0])
                try:
                    _, policies, _, _ = resolve_config(cls, spec.profile, {**m.options, **combo}, g.seeds[0], var,
                                                       spec.evaluation.image_size)
                except ConfigError as e:
                    field = str(e).split(":", 1)[0]
                    sect = "sweep" if field in combo or (field == "auto_alpha" and "alpha" in combo) else "options"
                    raise InputError(f"{where}.{sect}.{e}") from None
                except (TypeError, ValueError) as e:
                    raise InputError(f"{where}.options: {e}") from None
        strategy = m.selection or spec.selection.strategy
        if strategy == "best" and len(policies) > 1:
            path = f"{where}.selection" if m.selection else "selection.strategy"
            raise InputError(f"{path}: 'best' is for single-policy methods; {m.name} trains "
                             f"{', '.join(policies)}: use coordinate, full_grid or latest")
        if policies and strategy not in ("latest",) and spec.evaluation.val_episodes == 0:
            raise InputError(f"evaluation.val_episodes: checkpoint selection {strategy!r} needs validation "
                             f"episodes (or selection.strategy: latest)")
    for i, x in enumerate(spec.exclude):
        where = f"exclude[{i}]"
        # a method the grid does not run excludes nothing (an override narrowed grid.methods);
        # a name that is no method at all is a typo
        if x.method is not None and x.method not in labels and method_status(x.method)[0] == "unknown":
            raise InputError(f"{where}.method: {x.method!r} is not a method of this grid; "
                             f"known: {', '.join(sorted(labels))}")
        if x.task is not None and x.task not in TASK_NAMES:
            raise InputError(f"{where}.task: unknown task {x.task!r}; known: {', '.join(TASK_NAMES)}")
        if x.variation is not None and x.variation not in names:
            raise InputError(f"{where}.variation: {x.variation!r} is not a variation of this grid; "
                             f"known: {', '.join(repr(n) for n in names)}")


def _all_tasks(tasks) -> list[str]:
    out = []
    for t in tasks:
        out.extend([t] if isinstance(t, str) else t)
    return out


def spec_to_yaml(spec: Spec) -> str:
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
