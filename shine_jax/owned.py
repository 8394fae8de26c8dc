"""Quantities a config owns and hands down to its sections (one source per quantity).

A parent config (PlannerConfig, the simulator's EnvConfig) declares, per owned field, the
section fields it fills: ``OWNED = {"v_max": ("guidance.max_velocity", "mpc.v_max")}``.
``fill(parent)`` (called from the parent's ``__post_init__``) rewrites those section fields to
the parent's values, so a contradiction cannot be built:

- a section that the parent filled before (it carries a private mark, e.g. the section of a
  config passed to ``dataclasses.replace``) is simply refilled;
- a section the caller built with a different value there is *adopted* when the parent's field
  is still at its default (``PlannerConfig(mpc=MPCConfig(v_max=1.0))`` plans at 1.0 m/s
  everywhere); two sections asking for different values, or a value that disagrees with a
  parent field set too, is one ValueError naming both;
- a section value equal to the section class's default counts as not set.

Values that are functions of several owned ones (the network's history spacing, the MPC's
planning radius) are passed as ``extra``: filled too, never adopted (a section asking for a
different one is a ValueError). ``derived_keys(tree)`` lists, for the command-line
tree, every filled key with its source (shine_jax.overrides refuses to set them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

_MARK = "_filled_by_owner"


def _section_default(section: Any, name: str) -> Any:
    for f in dataclasses.fields(section):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:  # pragma: no cover
                return f.default_factory()
    return dataclasses.MISSING


def fill(parent: Any, owned: Mapping[str, tuple[str, ...]], *, extra: Mapping[str, Any] = ()
         ) -> None:
    """Fill parent's sections from its owned fields (in place on a frozen dataclass; call from
    __post_init__). owned: {parent field: ("section.field", ...)}; extra: {"section.field":
    value} filled as well (values derived from several owned fields; never adopted)."""
    parent_type = type(parent)
    defaults = {f.name: f.default for f in dataclasses.fields(parent)}
    # 1. adopt values the caller set on a section while the parent's field is at its default
    for name, targets in owned.items():
        value = getattr(parent, name)
        asked: dict[str, Any] = {}
        for target in targets:
            section_name, field = target.split(".", 1)
            section = getattr(parent, section_name)
            got = getattr(section, field)
            if getattr(section, _MARK, False) or got == value:
                continue
            if got == _section_default(section, field):
                continue
            asked[target] = got
        if not asked:
            continue
        values = set(asked.values())
        if len(values) > 1 or value != defaults.get(name, dataclasses.MISSING):
            parts = ", ".join(f"{t} = {v!r}" for t, v in asked.items())
            raise ValueError(
                f"{parent_type.__name__}: {parts} contradicts {name} = {value!r} ({name} fills "
                f"{', '.join(targets)}): set {parent_type.__name__}({name}=...) only")
        object.__setattr__(parent, name, values.pop())
    # 2. a value derived from several owned fields cannot be asked for on a section
    for target, value in dict(extra).items():
        section_name, field = target.split(".", 1)
        section = getattr(parent, section_name)
        got = getattr(section, field)
        if not (getattr(section, _MARK, False) or got == value
                or got == _section_default(section, field)):
            raise ValueError(f"{parent_type.__name__}: {target} = {got!r} is derived ({value!r} "
                             f"from the {parent_type.__name__} fields it follows): set those "
                             f"instead")
    # 3. fill every section from the (possibly adopted) owned values
    changes: dict[str, dict[str, Any]] = {}
    for name, targets in owned.items():
        for target in targets:
            section_name, field = target.split(".", 1)
            changes.setdefault(section_name, {})[field] = getattr(parent, name)
    for target, value in dict(extra).items():
        section_name, field = target.split(".", 1)
        changes.setdefault(section_name, {})[field] = value
    for section_name, fields in changes.items():
        section = getattr(parent, section_name)
        new = dataclasses.replace(section, **fields)
        object.__setattr__(new, _MARK, True)
        object.__setattr__(parent, section_name, new)


def derived_keys(tree: Any, prefix: str = "") -> dict[str, str]:
    """{dotted key: its source key} for every section field an owner in `tree` fills from an
    OWNED field (a tree of frozen dataclasses); `extra` values are not listed."""
    out: dict[str, str] = {}
    if not dataclasses.is_dataclass(tree):
        return out
    for name, targets in getattr(type(tree), "OWNED", {}).items():
        for target in targets:
            out[prefix + target] = prefix + name
    for f in dataclasses.fields(tree):
        value = getattr(tree, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(derived_keys(value, f"{prefix}{f.name}."))
    return out


__all__ = ["derived_keys", "fill"]
