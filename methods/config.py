"""Typed method configurations with named profiles: pydantic dataclasses (LeRobot-style).

Each method defines one ``MethodConfig`` subclass, decorated with ``pydantic.dataclasses.dataclass``
(``from pydantic.dataclasses import dataclass``), and registers its profiles in ``PROFILES``:
``paper`` (the paper's settings: the single source the hyperparameter table is rendered from),
``cpu`` (learns on a 2-core laptop) and ``smoke`` (seconds, for CI). Profiles change sizes and
counts, never code paths.

Pydantic validates every field against its annotation, strictly (``strict=True``): an ``int``
field takes an int and not a bool, a float or ``"3"``; a ``bool`` field only true/false; a
``str`` field only a string. Two annotations say what strictness would get wrong:

- ``Number`` (``int | float``) for a number field: the value is kept as it was given, an int
  stays an int, because a config is hashed into stage ids as it is and ``1`` and ``1.0`` hash
  differently (a field declared ``float`` would turn a sweep file's ``10`` into ``10.0``);
- ``ListOrTuple[list[...]]`` / ``ListOrTuple[tuple[...]]`` for a sequence field: it takes a list
  (sweep files, JSON records) or a tuple (Python) and holds the container it declares; its items
  stay strict.

Range and consistency checks are validators (``pydantic.field_validator`` / ``model_validator``)
that raise ``ConfigError``. Whatever is wrong, ``from_profile``, ``create`` and ``replace`` raise
``ConfigError`` with one line that begins with the field's name (``steps: must be positive, got
0``): the harness turns it into ``error: ...``, exit code 2.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import fields
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic import ConfigDict, Strict, ValidationError
from pydantic.dataclasses import dataclass

PROFILE_NAMES = ("smoke", "cpu", "paper")

T = TypeVar("T")
#: a number field: an int or a float, held as given (see the module doc)
Number = int | float
#: a sequence field that takes a list or a tuple and holds the container it names (module doc)
ListOrTuple = Annotated[T, Strict(False)]


class ConfigError(ValueError):
    """A bad configuration value; the message names the field."""


@dataclass(config=ConfigDict(strict=True))
class MethodConfig:
    PROFILES: ClassVar[dict[str, dict[str, Any]]] = {"smoke": {}, "cpu": {}, "paper": {}}
    #: fields added after results were recorded -> the value that reproduces the code from before
    #: them. At that value a field is left out of the config's identity (:meth:`identity`, what
    #: stage ids and config hashes are made of), so those results keep their ids; at any other
    #: value it is part of it. The config itself (records, checkpoints) always holds every field.
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {}
    #: fields only evaluation reads (a test-time detector): left out of the training stages'
    #: identity (:meth:`training_identity`), so changing them evaluates the same trainings
    EVALUATION_ONLY: ClassVar[tuple[str, ...]] = ()
    profile: str = "smoke"
    seed: int = 0

    def __post_init__(self) -> None:
        # pydantic calls this after validating; the standard library's dataclass decorator calls
        # it without validating anything, so a config class it made is refused where it is used
        cls = type(self)
        if "__dataclass_fields__" in vars(cls) and "__pydantic_validator__" not in vars(cls):
            raise TypeError(f"{cls.__name__}: a method config is a pydantic dataclass; decorate it with "
                            f"pydantic.dataclasses.dataclass, not dataclasses.dataclass")

    @classmethod
    def from_profile(cls, profile: str = "smoke", **overrides: Any) -> "MethodConfig":
        """The ``profile``'s values under ``overrides``; raises ConfigError naming the field."""
        if profile not in cls.PROFILES:
            raise ConfigError(f"profile: unknown profile {profile!r}; known: {', '.join(cls.PROFILES)}")
        return cls.create(**{**cls.PROFILES[profile], **overrides, "profile": profile})

    @classmethod
    def create(cls, **values: Any) -> "MethodConfig":
        """The config of exactly ``values`` (the fields' defaults for the rest, no profile's);
        an unknown option or a bad value raises ConfigError naming the field."""
        known = {f.name for f in fields(cls)}
        for k in values:
            if k not in known:
                raise ConfigError(f"{k}: unknown option for {cls.__name__}; known: {', '.join(sorted(known))}")
        try:
            return cls(**values)
        except ValidationError as e:
            raise config_error(e) from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def identity(cls, config: dict[str, Any]) -> dict[str, Any]:
        """``config`` (a ``to_dict``) without the added fields that hold their earlier behaviour's
        value (``ADDED_FIELDS``): what the harness hashes into stage ids."""
        added = cls.ADDED_FIELDS
        return {k: v for k, v in config.items() if not (k in added and v == added[k])}

    @classmethod
    def training_identity(cls, config: dict[str, Any]) -> dict[str, Any]:
        """:meth:`identity` without the evaluation-only fields: what training stage ids are made of."""
        return {k: v for k, v in cls.identity(config).items() if k not in cls.EVALUATION_ONLY}

    def replace(self, **kw: Any) -> "MethodConfig":
        """A copy with the fields ``kw`` names changed, validated as a new config."""
        return type(self).create(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **kw})


#: pydantic's error types for a value of the wrong type -> what the field expected
_EXPECTED = {"int_type": "an integer", "float_type": "a number", "bool_type": "true/false", "string_type": "a string",
             "dict_type": "a mapping", "list_type": "a list", "tuple_type": "a list", "none_required": "null"}


def config_error(e: ValidationError) -> ConfigError:
    """A pydantic ValidationError of a config as one ConfigError line that begins with the field:
    a validator's own ConfigError as it is; a wrong type as ``field: expected an integer, got
    'x'`` (``field: item 2: ...`` for an item of a sequence)."""
    errors = e.errors()
    first = errors[0]
    cause = (first.get("ctx") or {}).get("error")
    if isinstance(cause, ConfigError):
        return cause
    loc = first["loc"]
    field = str(loc[0]) if loc else "config"
    items = [p for p in loc[1:] if isinstance(p, int)]   # the rest of a location names union members
    where = "".join(f"item {i}: " for i in items)
    got = first.get("input")
    same = [x for x in errors if x["loc"][:1] == loc[:1] and [p for p in x["loc"][1:] if isinstance(p, int)] == items]
    if all(x["type"] in _EXPECTED for x in same):      # a union (Number, X | None) fails once a member
        expected = list(dict.fromkeys(_EXPECTED[x["type"]] for x in same))
        if "a number" in expected and "an integer" in expected:
            expected.remove("an integer")
        return ConfigError(f"{field}: {where}expected {' or '.join(expected)}, got {got!r}")
    if first["type"] == "greater_than" and first.get("ctx", {}).get("gt") == 0:
        return ConfigError(f"{field}: {where}must be positive, got {got!r}")
    if first["type"] == "literal_error":
        known = re.findall(r"'([^']*)'", str(first.get("ctx", {}).get("expected", "")))
        return ConfigError(f"{field}: {where}unknown {got!r}; known: {', '.join(known)}")
    msg = first["msg"]
    return ConfigError(f"{field}: {where}{msg[:1].lower()}{msg[1:]}, got {got!r}")
