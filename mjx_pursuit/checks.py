"""The one config idiom: range checks for the fields of every frozen config dataclass
(EnvConfig, PPOConfig, BCTDConfig, the off-policy configs, TrainConfig), called from their
`__post_init__`, and `Config`, the base that gives each `replace`, `to_dict` and a generic
nested `from_dict`.

Each raises ValueError naming the config class and the field, so a bad value (NaN, a
negative learning rate, a probability above 1, a seed JAX would silently truncate) is
refused where the config is built, before anything trains on it or writes it down.
Only the standard library is imported, so the command line can check seeds before it
imports JAX. `OneLineParser` is the argument parser of every command line (`mjx-pursuit`,
the scene builder): bad arguments are one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import typing

SEED_LIMIT = 2**31
"""Seeds lie in [0, SEED_LIMIT). JAX keeps 32 bits of a seed (2**32 gives the key of 0),
and evaluation adds offsets to it, so the upper half stays free for those."""


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments are one line too: the error and where to find the usage (exit code 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _fail(cfg, name: str, rule: str, value) -> None:
    raise ValueError(f"{type(cfg).__name__}.{name} must be {rule}, got {value!r}")


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def require_int(cfg, names, low: int = 1) -> None:
    """Each field is an integer (not a bool) of at least `low`."""
    for name in names:
        value = getattr(cfg, name)
        if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
            _fail(cfg, name, f"an integer of at least {low}", value)


def require_count_range(cfg, name: str, low: int) -> None:
    """The field is None or a pair (lo, hi) of integers with low <= lo <= hi."""
    value = getattr(cfg, name)
    if value is None:
        return
    ok = (isinstance(value, tuple) and len(value) == 2
          and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in value)
          and low <= value[0] <= value[1])
    if not ok:
        _fail(cfg, name, f"None or a pair (lo, hi) of integers with {low} <= lo <= hi", value)


def require_one_of(cfg, name: str, choices) -> None:
    """The field is one of `choices`."""
    value = getattr(cfg, name)
    if value not in choices:
        _fail(cfg, name, f"one of {tuple(choices)}", value)


def require_positive(cfg, names) -> None:
    """Each field is a finite number above 0 (learning rates, clip ranges, norms)."""
    for name in names:
        value = getattr(cfg, name)
        if not _is_number(value) or value <= 0:
            _fail(cfg, name, "a finite number above 0", value)


def require_non_negative(cfg, names) -> None:
    """Each field is a finite number of at least 0 (loss weights)."""
    for name in names:
        value = getattr(cfg, name)
        if not _is_number(value) or value < 0:
            _fail(cfg, name, "a finite number of at least 0", value)


def require_in(cfg, name: str, low: float, high: float, *, low_open: bool = False,
               high_open: bool = False) -> None:
    """The field is a finite number in the interval from low to high (closed unless said)."""
    value = getattr(cfg, name)
    above = _is_number(value) and (value > low if low_open else value >= low)
    below = _is_number(value) and (value < high if high_open else value <= high)
    if not (above and below):
        _fail(cfg, name, f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}", value)


def require_widths(cfg, name: str) -> None:
    """The field is a non-empty sequence of layer widths, each an integer of at least 1."""
    value = tuple(getattr(cfg, name))
    if not value or not all(isinstance(w, numbers.Integral) and not isinstance(w, bool) and w >= 1
                            for w in value):
        _fail(cfg, name, "one or more layer widths, each an integer of at least 1", value)


def require_seed(cfg, name: str, count: int = 1) -> None:
    """The field and the `count - 1` seeds after it lie in [0, SEED_LIMIT)."""
    value = getattr(cfg, name)
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or not 0 <= value <= SEED_LIMIT - count:
        with_ = f" (with the {count - 1} seeds after it below {SEED_LIMIT})" if count > 1 else ""
        _fail(cfg, name, f"an integer in [0, {SEED_LIMIT - count}]{with_}", value)


def seed_problem(value: int, count: int = 1) -> str | None:
    """Why `value` (with `count` seeds from it) is not a usable seed, or None: for the
    command line, which checks seeds before building any config."""
    if 0 <= value <= SEED_LIMIT - count:
        return None
    return f"seeds must lie in [0, {SEED_LIMIT - 1}], got {value}" + (
        f" with {count} seeds from it" if count > 1 else "")


def parse_count_ranges(text: str) -> tuple[tuple[int, int], ...]:
    """A scene family's counts: '2-5,0-6,1-2' -> ((2, 5), (0, 6), (1, 2)) for pursuers,
    obstacles and evaders; '3' is 3-3. ValueError naming the expected form otherwise."""
    try:
        ranges = tuple(tuple(int(v) for v in (p.split("-") if "-" in p else (p, p))) for p in text.split(","))
    except ValueError:
        ranges = ()
    if len(ranges) != 3 or any(len(r) != 2 or not 0 <= r[0] <= r[1] for r in ranges):
        raise ValueError(f"expected three count ranges N,M,K such as 2-5,0-6,1-2 (pursuers, obstacles, evaders), "
                         f"got {text!r}")
    return ranges


def from_dict(cls, d: dict):
    """An instance of the config dataclass `cls` from `dataclasses.asdict` output or its
    JSON: nested configs are built from their dicts, lists become tuples, fields missing
    from `d` take their defaults, and an unknown field is a ValueError naming it."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a dict of fields, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {unknown}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in d.items():
        kind = hints.get(name)
        if isinstance(kind, type) and dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = from_dict(kind, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


class Config:
    """Base of the frozen config dataclasses: `replace`, `to_dict` and `from_dict`."""

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        return from_dict(cls, d)
