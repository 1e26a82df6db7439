"""The search space: what a runner's ``search_space(trial)`` suggests, recorded as Optuna
distributions, narrowed as the tune file says, and the trial a runner's ``search_space`` sees.

A tune file's ``search_space`` maps a parameter to ``{low, high}`` (inside the runner's range,
optional ``step``), a list (some of the runner's choices, or values inside its range) or one value
(fixed). A trial's options are the runner's ``search_space`` run on the study's distributions
(``tune_options``) or on fixed parameters (``options_for``): a runner may also set options it does
not suggest.
"""
from __future__ import annotations

import json
from typing import TYPE_CHECKING

from harness.cli.errors import InputError
from harness.sweep.spec import method_status

if TYPE_CHECKING:
    from harness.tune.spec import TuneSpec


class _Recorder:
    """Stands in for an Optuna trial to record what a runner's ``search_space`` suggests."""

    def __init__(self):
        self.space: dict = {}

    def suggest_float(self, name, low, high, *, step=None, log=False):
        from optuna.distributions import FloatDistribution
        self.space[name] = FloatDistribution(low, high, log=log, step=step)
        return low

    def suggest_int(self, name, low, high, *, step=1, log=False):
        from optuna.distributions import IntDistribution
        self.space[name] = IntDistribution(low, high, log=log, step=step)
        return low

    def suggest_categorical(self, name, choices):
        from optuna.distributions import CategoricalDistribution
        self.space[name] = CategoricalDistribution(list(choices))
        return list(choices)[0]


def runner_space(cls) -> dict:
    """The runner's search space as Optuna distributions, in the order it suggests them."""
    if not cls.implements("search_space"):
        raise InputError(f"method: {cls.name} declares no search_space(trial) to tune")
    rec = _Recorder()
    cls.search_space(rec)
    return rec.space


def space_of(tune: TuneSpec) -> dict:
    """The study's space: the runner's, each parameter the tune file names narrowed as it says."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
    _, cls, _ = method_status(tune.method)
    base = runner_space(cls)
    for k in tune.search_space:
        if k not in base:
            raise InputError(f"search_space.{k}: unknown parameter {k!r}; {cls.name}'s search space: {', '.join(base)}")
    out = {}
    for k, d in base.items():
        if k not in tune.search_space:
            out[k] = d
            continue
        v, where = tune.search_space[k], f"search_space.{k}"
        if isinstance(v, dict):
            if isinstance(d, CategoricalDistribution):
                raise InputError(f"{where}: {k} is a choice among {_fmt_choices(d.choices)}, not a range; give a list")
            extra = set(v) - {"low", "high", "step"}
            if extra or not {"low", "high"} <= set(v):
                raise InputError(f"{where}: a range is {{low, high}} (optional step), "
                                 f"got keys {', '.join(map(str, v))}")
            lo, hi = (_number(v[b], f"{where}.{b}", isinstance(d, IntDistribution)) for b in ("low", "high"))
            for b, x in (("low", lo), ("high", hi)):
                if not d.low <= x <= d.high:
                    raise InputError(f"{where}.{b}: {x!r} is outside {cls.name}'s range [{d.low}, {d.high}]")
            if lo > hi:
                raise InputError(f"{where}: low {lo!r} is above high {hi!r}")
            step = _number(v["step"], f"{where}.step", isinstance(d, IntDistribution)) if "step" in v else d.step
            try:
                out[k] = (IntDistribution(int(lo), int(hi), log=d.log, step=int(step or 1))
                          if isinstance(d, IntDistribution) else FloatDistribution(lo, hi, log=d.log, step=step))
            except ValueError as e:
                raise InputError(f"{where}: {e}") from None
            continue
        choices = v if isinstance(v, list) else [v]
        if not choices:
            raise InputError(f"{where}: at least one value is needed")
        if isinstance(d, CategoricalDistribution):
            if any(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d.choices):
                choices = [_number(c, where, False) if isinstance(c, str) else c for c in choices]   # YAML's 1e-5
            for i, c in enumerate(choices):
                if not any(_same(c, x) for x in d.choices):
                    raise InputError(f"{where}{f'[{i}]' if isinstance(v, list) else ''}: {c!r} is not one of "
                                     f"{cls.name}'s choices {_fmt_choices(d.choices)}")
        else:
            choices = [_number(c, f"{where}[{i}]", isinstance(d, IntDistribution)) for i, c in enumerate(choices)]
            for i, c in enumerate(choices):
                if not d.low <= c <= d.high:
                    raise InputError(f"{where}[{i}]: {c!r} is outside {cls.name}'s range [{d.low}, {d.high}]")
        if len(set(map(repr, choices))) != len(choices):
            raise InputError(f"{where}: repeated values {choices}")
        out[k] = CategoricalDistribution(choices)
    return out


def _number(x, where: str, integer: bool):
    if isinstance(x, str):          # YAML 1.1 reads 1e-5 as a string
        try:
            x = float(x)
        except ValueError:
            pass
    if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and not float(x).is_integer()):
        raise InputError(f"{where}: expected {'an integer' if integer else 'a number'}, got {x!r}")
    return int(x) if integer else float(x)


def _same(a, b) -> bool:
    """Equal and of the same kind (True is not 1)."""
    return a == b and (isinstance(a, bool) == isinstance(b, bool)) and (a is None) == (b is None)


def _fmt_choices(choices) -> str:
    return ", ".join(repr(c) for c in choices)


def dist_values(d) -> list:
    """A distribution's choices, or its range's two ends."""
    from optuna.distributions import CategoricalDistribution
    return list(d.choices) if isinstance(d, CategoricalDistribution) else [d.low, d.high]


def first_value(d):
    """A distribution's first choice, or its range's low end: the value a check or a dry run uses."""
    return dist_values(d)[0]


def dist_json(d) -> dict:
    """A distribution as Optuna's JSON (what the study's definition and the dry run record)."""
    from optuna.distributions import distribution_to_json
    return json.loads(distribution_to_json(d))


class NarrowedTrial:
    """An Optuna trial as a runner's ``search_space`` sees it: each suggestion uses the study's
    distribution of that parameter (the tune file's narrowing) in place of the runner's."""

    def __init__(self, trial, space: dict):
        self._trial, self._space = trial, space

    def _suggest(self, name: str, fallback):
        from optuna.distributions import CategoricalDistribution, IntDistribution
        d = self._space.get(name) or fallback()
        if isinstance(d, CategoricalDistribution):
            return self._trial.suggest_categorical(name, list(d.choices))
        if isinstance(d, IntDistribution):
            return self._trial.suggest_int(name, d.low, d.high, step=d.step, log=d.log)
        return self._trial.suggest_float(name, d.low, d.high, step=d.step, log=d.log)

    def suggest_float(self, name, low, high, *, step=None, log=False):
        from optuna.distributions import FloatDistribution
        return self._suggest(name, lambda: FloatDistribution(low, high, log=log, step=step))

    def suggest_int(self, name, low, high, *, step=1, log=False):
        from optuna.distributions import IntDistribution
        return self._suggest(name, lambda: IntDistribution(low, high, log=log, step=step))

    def suggest_categorical(self, name, choices):
        from optuna.distributions import CategoricalDistribution
        return self._suggest(name, lambda: CategoricalDistribution(list(choices)))

    def __getattr__(self, name):
        return getattr(self._trial, name)


def options_for(tune: TuneSpec, params: dict) -> dict:
    """The method options a trial trains with, beyond ``budget.options``: the runner's
    ``search_space`` run on fixed parameters (it may also set options it does not suggest)."""
    from optuna.trial import FixedTrial
    _, cls, _ = method_status(tune.method)
    return cls.search_space(NarrowedTrial(FixedTrial(params), {}))


def tune_options(tune: TuneSpec, trial, space: dict) -> dict:
    """The trial's options: the runner's ``search_space`` on the study's (narrowed) distributions."""
    _, cls, _ = method_status(tune.method)
    return cls.search_space(NarrowedTrial(trial, space))
