"""Overrides of a TrainConfig written as dotted paths, for comparing learning configs
(`train --set`, studies): `bctd.label_smoothing=0.5`, `ppo.num_envs=1024`.

The task itself (`env.*`) cannot be overridden: it is frozen (docs/task.md), and a sweep
exists to compare ways of learning it. Only how MJX computes it may be chosen
(`HOW_PHYSICS_RUNS`): `env.mjx_substep`, `env.mjx_impl` with `env.warp_envs` (MuJoCo Warp
and the envs its pool of contacts holds), and `env.physics_variant` among the variants that
leave the calibration where it is (`CALIBRATED_VARIANTS`). Values are read as the type the field has now: ints
accept `3e6`, floats `none` only where the field may be None, tuples of ints as `a/b/c`.
"""

from __future__ import annotations

import dataclasses
import types
import typing

from mjx_pursuit import checks
from mjx_pursuit.env.config import CALIBRATED_VARIANTS

HOW_PHYSICS_RUNS = ("mjx_substep", "physics_variant", "mjx_impl", "warp_envs")
"""The env fields an override may set: how MJX steps the task, not what the task is."""


def _accepts_none(obj, name: str) -> bool:
    hint = typing.get_type_hints(type(obj)).get(name)
    return hint is not None and type(None) in typing.get_args(hint) and (
        typing.get_origin(hint) in (typing.Union, types.UnionType))


def _parse_value(text: str, obj, name: str):
    current = getattr(obj, name)
    where = f"{type(obj).__name__}.{name}"
    if text.lower() == "none" and (current is None or _accepts_none(obj, name)):
        return None
    if dataclasses.is_dataclass(current):
        raise ValueError(f"{where} is a config of its own: override its fields ({name}.FIELD=VALUE)")
    if isinstance(current, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{where}: expected true or false, got {text!r}")
        return text.lower() in ("true", "1")
    try:
        if isinstance(current, int):
            try:
                return int(text)
            except ValueError:
                value = float(text)
                if value != int(value):
                    raise ValueError from None
                return int(value)
        if isinstance(current, float) or current is None:
            return float(text)
        if isinstance(current, tuple):
            return tuple(int(x) for x in text.split("/"))
    except (ValueError, OverflowError):
        kind = ("ints a/b/c" if isinstance(current, tuple) else
                "an integer" if isinstance(current, int) else "a number")
        raise ValueError(f"{where}: expected {kind}, got {text!r}") from None
    return text


def apply_overrides(cfg, overrides: list[str]):
    """cfg with each 'a.b=value' override applied. The config is built, and so checked,
    once after all of them: overrides that are valid together are accepted in any order."""
    if not overrides:
        return cfg
    tree = dataclasses.asdict(cfg)
    for item in overrides:
        path, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"override {item!r}: expected FIELD=VALUE")
        names = path.strip().split(".")
        if names[0] == "env" and (len(names) != 2 or names[1] not in HOW_PHYSICS_RUNS):
            raise ValueError(f"override {item!r}: the task (env.*) is frozen (docs/task.md); sweep the learning only "
                             f"(of env, only {', '.join(HOW_PHYSICS_RUNS)} may be set)")
        if names == ["env", "physics_variant"] and text.strip() not in CALIBRATED_VARIANTS:
            raise ValueError(f"override {item!r}: that physics variant moves the frozen calibration; choose one of "
                             f"{', '.join(CALIBRATED_VARIANTS)}")
        obj, node = cfg, tree  # the config holding the next name, and its dict
        for i, name in enumerate(names):
            if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)}:
                raise ValueError(f"override {item!r}: {type(obj).__name__} has no field {name!r}")
            if i < len(names) - 1:
                obj, node = getattr(obj, name), node[name]
        node[names[-1]] = _parse_value(text.strip(), obj, names[-1])
    return checks.from_dict(type(cfg), tree)


def holds(cfg, overrides: list[str]) -> bool:
    """Whether cfg already has every override's value (nothing is built, so this is safe
    inside a config's own checks)."""
    for item in overrides:
        path, _, text = item.partition("=")
        *parents, name = path.strip().split(".")
        obj = cfg
        for parent in parents:
            obj = getattr(obj, parent)
        if _parse_value(text.strip(), obj, name) != getattr(obj, name):
            return False
    return True


def parse_variant(text: str) -> tuple[str, list[str]]:
    """'NAME:FIELD=VALUE,...' -> (NAME, [overrides]); NAME becomes a folder name."""
    name, sep, rest = text.partition(":")
    if not sep or not name or name.startswith(".") or not all(c.isalnum() or c in "_-." for c in name):
        raise ValueError(f"variant {text!r}: expected NAME:FIELD=VALUE,... (NAME in letters, digits, _-., "
                         "not starting with '.')")
    return name, [s for s in rest.split(",") if s.strip()]
