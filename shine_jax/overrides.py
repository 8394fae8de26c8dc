"""Config trees of frozen dataclasses: plain dicts, dotted overrides, files, one-line errors.

    tree = resolve(Config(), files=["run.toml"], assignments=["planner.mpc.half_planes=true"],
                   derived={"planner.guidance.robot_radius": "env.robot_radius"})

A tree is a frozen dataclass whose fields are leaves (bool, int, float, str, None, tuples) or
nested dataclasses (sections). Leaves are addressed by dotted keys ("planner.mpc.dt"). Strings
from the command line are parsed by the field's annotated type: bool (true/false, yes/no, 1/0,
on/off), int, float, str, X | None ("none" or "null" for None), tuples ("3,5"; "" for the empty
tuple; JSON for nested ones, e.g. "[[0,1,2,3]]"). Values from JSON/TOML files are checked
against the same types (lists become tuples, ints are accepted for floats).

Derived keys are filled from one source key when the tree is resolved (optionally through a
function) and cannot be set; a file that records them (a result's "config") must agree with
their source for plain copies. Every section is rebuilt with its constructor, so __post_init__
validation runs; its ValueError becomes a one-line ConfigError naming the section.

Imports only the standard library (and shine_jax.errors).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import sys
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from shine_jax.errors import UserError

#: derived key -> source key, or (source key or keys, function of the source values)
Derived = Mapping[str, "str | tuple[str | tuple[str, ...], Callable[..., Any]]"]

_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")
_NONE = ("none", "null")


class ConfigError(UserError):
    """A bad config key, value or file; str() is one line naming the key."""


# -- tree <-> dict -------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_dict(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def to_dict(tree: Any) -> dict:
    """The tree as a plain dict (sections as dicts, tuples as lists), JSON-ready."""
    return {f.name: _plain(getattr(tree, f.name)) for f in dataclasses.fields(tree)}


def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that does not evaluate: fall back to the values' types
        return {}


def _is_section(value: Any) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def leaves(tree: Any, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """{dotted key: (annotation, value)} of every leaf of the tree."""
    hints = _hints(type(tree))
    out: dict[str, tuple[Any, Any]] = {}
    for f in dataclasses.fields(tree):
        value = getattr(tree, f.name)
        key = f"{prefix}{f.name}"
        if _is_section(value):
            out.update(leaves(value, key + "."))
        else:
            out[key] = (hints.get(f.name, type(value)), value)
    return out


def sections(tree: Any, prefix: str = "") -> list[str]:
    """Dotted names of the tree's sections (nested dataclasses)."""
    out = []
    for f in dataclasses.fields(tree):
        value = getattr(tree, f.name)
        if _is_section(value):
            out.append(prefix + f.name)
            out.extend(sections(value, f"{prefix}{f.name}."))
    return out


def _build(tree: Any, values: Mapping[str, Any], prefix: str = "") -> Any:
    """The tree with leaf values (dotted keys) replaced; sections rebuilt where changed."""
    changes = {}
    for f in dataclasses.fields(tree):
        value = getattr(tree, f.name)
        key = f"{prefix}{f.name}"
        if _is_section(value):
            new = _build(value, values, key + ".")
            if new is not value:
                changes[f.name] = new
        elif key in values and not _same(values[key], value):
            changes[f.name] = values[key]
    if not changes:
        return tree
    try:
        return dataclasses.replace(tree, **changes)
    except (ValueError, TypeError) as e:
        where = prefix[:-1] or "config"
        raise ConfigError(f"{where}: {_one_line(e)}") from None


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


# -- keys ----------------------------------------------------------------------------------------


def nearest(key: str, keys: Sequence[str], n: int = 3) -> list[str]:
    """Up to n valid keys closest to key (difflib; also keys that share its last component)."""
    keys = list(keys)
    close = difflib.get_close_matches(key, keys, n=n, cutoff=0.6)
    last = key.rsplit(".", 1)[-1]
    close += [k for k in keys if k.rsplit(".", 1)[-1] == last and k not in close]
    if not close:
        tails = {k.rsplit(".", 1)[-1]: k for k in keys}
        close = [tails[t] for t in difflib.get_close_matches(last, list(tails), n=n, cutoff=0.6)]
    if not close:
        close = difflib.get_close_matches(key, keys, n=n, cutoff=0.0)
    return close[:n]


def unknown_key(key: str, tree: Any, exclude: Sequence[str] = ()) -> ConfigError:
    """The ConfigError of a key that is not a leaf of the tree, naming the nearest settable
    keys (leaves not in exclude)."""
    settable = [k for k in leaves(tree) if k not in set(exclude)]
    if key in sections(tree):
        some = [k for k in settable if k.startswith(key + ".")][:3]
        return ConfigError(f"{key} is a section, not a value; set one of its keys, e.g. "
                           f"{', '.join(some)}")
    return ConfigError(f"unknown config key {key!r}; nearest: "
                       f"{', '.join(nearest(key, settable))}")


# -- values --------------------------------------------------------------------------------------


def _union_args(annotation: Any) -> tuple | None:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return typing.get_args(annotation)
    return None


def _describe(annotation: Any) -> str:
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def parse_text(text: str, annotation: Any, key: str = "value") -> Any:
    """A command-line string as a value of the annotated type; ConfigError if it is not one."""
    options = _union_args(annotation)
    if options is not None:
        rest = [a for a in options if a is not type(None)]
        if type(None) in options and text.strip().lower() in _NONE:
            return None
        errors = []
        for a in rest:
            try:
                return parse_text(text, a, key)
            except ConfigError as e:
                errors.append(e)
        raise ConfigError(f"bad value {text!r} for {key}: expected {_describe(annotation)}")
    origin = typing.get_origin(annotation)
    if annotation is tuple or origin is tuple:
        s = text.strip()
        if s.startswith("["):
            try:
                return coerce(json.loads(s), annotation, key)
            except json.JSONDecodeError:
                raise ConfigError(f"bad value {text!r} for {key}: not JSON") from None
        items = [] if not s else [p.strip() for p in s.split(",")]
        return coerce(items, annotation, key, parse_strings=True)
    if annotation is bool:
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ConfigError(f"bad value {text!r} for {key}: expected true or false")
    if annotation is int:
        try:
            return int(text)
        except ValueError:
            raise ConfigError(f"bad value {text!r} for {key}: expected an integer") from None
    if annotation is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"bad value {text!r} for {key}: expected a number") from None
    if annotation is str:
        return text
    if annotation is type(None):
        if text.strip().lower() in _NONE:
            return None
        raise ConfigError(f"bad value {text!r} for {key}: expected none")
    raise ConfigError(f"{key}: cannot parse a value of type {_describe(annotation)}")


def coerce(value: Any, annotation: Any, key: str = "value", *, parse_strings: bool = False
           ) -> Any:
    """A JSON/TOML value checked against (and converted to) the annotated type: lists become
    tuples, ints floats where a float is expected. parse_strings: strings are parsed as text."""
    if parse_strings and isinstance(value, str):
        return parse_text(value, annotation, key)
    options = _union_args(annotation)
    if options is not None:
        if value is None and type(None) in options:
            return None
        for a in options:
            if a is type(None):
                continue
            try:
                return coerce(value, a, key, parse_strings=parse_strings)
            except ConfigError:
                pass
        raise ConfigError(f"bad value {value!r} for {key}: expected {_describe(annotation)}")
    origin = typing.get_origin(annotation)
    if annotation is tuple or origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"bad value {value!r} for {key}: expected a list")
        args = typing.get_args(annotation)
        if not args:
            return tuple(_freeze(v) for v in value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], key, parse_strings=parse_strings) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"bad value {_show(value)} for {key}: expected {len(args)} "
                              f"values ({_describe(annotation)})")
        return tuple(coerce(v, a, key, parse_strings=parse_strings)
                     for v, a in zip(value, args, strict=True))
    if annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif annotation is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif annotation is str:
        if isinstance(value, str):
            return value
    elif annotation is type(None):
        if value is None:
            return None
    elif annotation is Any:
        return _freeze(value)
    raise ConfigError(f"bad value {_show(value)} for {key}: expected {_describe(annotation)}")


def _freeze(value: Any) -> Any:
    return tuple(_freeze(v) for v in value) if isinstance(value, list | tuple) else value


def _show(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, list | tuple) else repr(value)


# -- files ---------------------------------------------------------------------------------------


def load_file(path: str | Path) -> dict:
    """A partial tree from a JSON or TOML file (by suffix: .toml is TOML, else JSON). A result
    file that holds the tree under "config" (e.g. metrics.json) gives that tree."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config file {path}: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {path} is not UTF-8 text (byte {e.start})") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ValueError as e:
        raise ConfigError(f"config file {path} does not parse: {_one_line(e)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a table (a JSON object)")
    if isinstance(data.get("config"), dict):
        data = data["config"]
    return data


def flatten(data: Mapping, prefix: str = "") -> dict[str, Any]:
    """{dotted key: value} of a nested dict (tables become dotted prefixes)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


# -- resolution ----------------------------------------------------------------------------------


def _split(assignment: str) -> tuple[str, str]:
    key, sep, text = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set expects KEY=VALUE, got {assignment!r}")
    return key.strip(), text


def _derived_message(key: str, source: str) -> ConfigError:
    return ConfigError(f"{key} is derived from {source}: set {source} instead")


def resolve(base: Any, *, files: Sequence[str | Path | Mapping] = (),
            assignments: Sequence[str] = (), values: Mapping[str, Any] | None = None,
            derived: Derived | None = None) -> Any:
    """The base tree with, in order, each file (a path, or an already loaded dict: a partial
    tree), then values ({dotted key: typed value}), then assignments ("KEY=VALUE" strings)
    applied, and the derived keys filled from their sources. Raises ConfigError (one line)."""
    derived = dict(derived or {})
    table = leaves(base)
    current = {k: v for k, (_, v) in table.items()}
    recorded: dict[str, tuple[Any, str]] = {}  # derived values a file gave: checked at the end

    def source_of(key: str) -> str:
        d = derived[key]
        src = d if isinstance(d, str) else d[0]
        while isinstance(src, str) and src in derived:  # follow a chain to its root
            d = derived[src]
            src = d if isinstance(d, str) else d[0]
        return src if isinstance(src, str) else " and ".join(src)

    def check_key(key: str) -> Any:
        if key not in table:
            raise unknown_key(key, base, exclude=list(derived))
        return table[key][0]

    for item in files:
        data = item if isinstance(item, Mapping) else load_file(item)
        where = "config" if isinstance(item, Mapping) else str(item)
        for key, value in flatten(data).items():
            try:
                annotation = check_key(key)
                value = coerce(value, annotation, key)
            except ConfigError as e:
                if isinstance(item, Mapping):
                    raise
                raise ConfigError(f"{where}: {e}") from None
            if key in derived:
                recorded[key] = (value, where)
                continue
            current[key] = value
    for key, value in (values or {}).items():
        annotation = check_key(key)
        if key in derived:
            raise _derived_message(key, source_of(key))
        current[key] = coerce(value, annotation, key)
    for assignment in assignments:
        key, text = _split(assignment)
        annotation = check_key(key)
        if key in derived:
            raise _derived_message(key, source_of(key))
        current[key] = parse_text(text, annotation, key)
    for key, d in derived.items():
        check_key(key)
        source, fn = (d, None) if isinstance(d, str) else d
        if fn is None:
            value = current[source]
        else:
            for s in (source,) if isinstance(source, str) else source:
                check_key(s)
            value = fn(*(current[s] for s in ((source,) if isinstance(source, str)
                                              else source)))
        current[key] = coerce(value, table[key][0], key)
        if key in recorded and fn is None and recorded[key][0] != current[key]:
            got, where = recorded[key]
            raise ConfigError(f"{where}: {key} = {_show(got)} disagrees with its source "
                              f"{source} = {_show(current[source])}; {key} is derived: set "
                              f"{source} instead")
    try:
        return _build(base, current)
    except ConfigError as e:  # an invalid combination: say which files took part
        paths = [str(item) for item in files if not isinstance(item, Mapping)]
        if not paths:
            raise
        raise ConfigError(f"{e} (settings from {', '.join(paths)})") from None


# -- argparse ------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add --set KEY=VALUE (repeatable), --config FILE (repeatable) and --print-config."""
    group = parser.add_argument_group(
        "configuration", "every setting of the config tree (docs/config.md); later ones win: "
        "--config files in order, then --set")
    group.add_argument("--set", dest="set", action="append", default=[], metavar="KEY=VALUE",
                       help="set one value by its dotted key, e.g. planner.mpc.half_planes=true "
                       "(repeatable; --print-config lists the keys)")
    group.add_argument("--config", dest="config_files", action="append", default=[],
                       metavar="FILE", help="a partial tree from JSON or TOML (or a result "
                       "file such as metrics.json, whose tree is under \"config\"); repeatable")
    group.add_argument("--print-config", action="store_true",
                       help="print the resolved tree as JSON and exit")
    parser.set_defaults(_config_prog=parser.prog)
    return parser


def from_args(args: argparse.Namespace, base: Any, *, values: Mapping[str, Any] | None = None,
              derived: Derived | None = None,
              adjust: Callable[[Any], Any] | None = None) -> Any:
    """The tree resolved from args (add_arguments' options) over base, with the command's
    everyday flags as values, then adjust(tree) if given. ConfigError: one line on stderr, exit
    status 2. --print-config: print the tree and exit 0."""
    prog = getattr(args, "_config_prog", None) or Path(sys.argv[0]).name
    try:
        tree = resolve(base, files=getattr(args, "config_files", ()) or (),
                       assignments=getattr(args, "set", ()) or (), values=values,
                       derived=derived)
        if adjust is not None:
            tree = adjust(tree)
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if getattr(args, "print_config", False):
        print(json.dumps(to_dict(tree), indent=2))
        raise SystemExit(0)
    return tree
