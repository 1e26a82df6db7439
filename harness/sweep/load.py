"""Reading a sweep file: YAML -> the document after its profile and overrides -> the typed
:class:`~harness.sweep.spec.Spec`, or one line naming the YAML path of what is wrong::

    grid.methods[2].name: unknown method 'vox_act'; known: act, bimanual_peracts, ...

Order of application: the file, then its ``profiles.<profile>`` overrides, then ``key=value``
overrides from the command line (dotted paths, list items by index: ``grid.methods.0.options.x=1``;
values are parsed as YAML, so ``grid.seeds=[0,1]`` is a list). An error in a value an override
set says where it came from (``profiles.cpu.``, ``command line: ``).
"""
from __future__ import annotations

import copy
import os
import re
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from harness.cli.errors import InputError
from harness.sweep.spec import PROFILES, Spec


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
    """The typed spec of ``doc``: its structure and its meaning checked by the models' validators
    (a method's ``options_from`` read on the way); an InputError names the first thing wrong."""
    try:
        return Spec.model_validate(doc)
    except ValidationError as e:
        raise InputError(validation_message(e, origin or {})) from None


def validation_message(e: ValidationError, origin: dict, root: type[BaseModel] | None = None) -> str:
    """A pydantic error of model ``root`` (default :class:`Spec`) as one line naming the path."""
    err = e.errors()[0]
    loc = [p for p in err["loc"] if isinstance(p, int) or re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", str(p))
           and not (str(p) in ("str", "int", "list", "dict", "float", "bool", "literal_error"))]
    path = fmt_path(loc)
    if err["type"] == "meaning":              # a validator's check (see meaning()): its own path continues loc's
        path = ((fmt_path(loc) if loc else "") + err["ctx"]["at"]).lstrip(".") or "(top level)"
        msg = err["ctx"]["msg"]
    elif err["type"] == "extra_forbidden":
        known = _known_keys(loc[:-1], root)
        msg = f"unknown key {loc[-1]!r}" + (f"; known: {', '.join(known)}" if known else "")
    elif err["type"] == "missing":
        msg = "required key is missing"
    else:
        msg = f"{err['msg']}, got {err.get('input')!r}"
    return f"{origin_of(path, origin)}{path}: {msg}"
