"""A node's parameters as one dataclass: each default, type, allowed values and description once.

The fields made with ``param()`` are the parameters; a field that is itself such a dataclass
nests its parameters under its name and a dot (``agent.lr``), as a ROS 2 params file nests
mappings (``agent: {lr: ...}``). From the dataclass come the ROS parameter declarations with
their descriptions (``declare``), the YAML defaults installed to ``share/<package>/config/``
(``render_yaml``; tests keep each file equal to it) and, for ``train``, the flags and the keys
of ``--config``. ROS is imported only by ``declare``, so the cores use the rest without it. A
package of its own: the simulator's nodes and the learner's share it, and the learner imports no
simulator code.

    python -m vibr_params vibr_sim.node:SimParameters src/vibr_sim/config/sim.yaml

writes a package's YAML file from its dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

KINDS = (bool, int, float, str, list)


def param(default: Any, help: str, choices: Sequence[str] | None = None) -> Any:
    """A parameter field with its description (and allowed values), the one place both live."""
    meta = {"help": help, "choices": tuple(choices) if choices else None}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: dataclasses.replace(default), metadata=meta)
    return field(default=default, metadata=meta)


def internal(default: Any, why: str) -> Any:
    """A field that is not a parameter: code sets it (``why`` says from what)."""
    return field(default=default, metadata={"help": why, "parameter": False})


@dataclass(frozen=True)
class Spec:
    """One parameter: its dotted name, type (``item``: a list's element type) and description."""

    name: str
    kind: type
    item: type | None
    help: str
    choices: tuple[str, ...] | None
    default: Any
    metadata: Mapping[str, Any]


def _is_parameter(f: dataclasses.Field) -> bool:
    return f.metadata.get("parameter", True) and "help" in f.metadata


@functools.cache
def specs(cls: type) -> tuple[Spec, ...]:
    """Every parameter of ``cls``, nested ones under ``<field>.``, in field order."""
    hints = typing.get_type_hints(cls)
    out: list[Spec] = []
    for f in dataclasses.fields(cls):
        if not _is_parameter(f):
            continue
        hint = hints[f.name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(hint):
            out += [dataclasses.replace(s, name=f"{f.name}.{s.name}", default=_get(default, s.name))
                    for s in specs(hint)]
            continue
        kind, item = hint, None
        if typing.get_origin(hint) is list:
            kind, item = list, typing.get_args(hint)[0]
        if kind not in KINDS:
            raise TypeError(f"{cls.__name__}.{f.name}: parameters are bool, int, float, str or list, not {hint}")
        out.append(Spec(f.name, kind, item, f.metadata["help"], f.metadata.get("choices"), default, f.metadata))
    return tuple(out)


def names(cls: type) -> tuple[str, ...]:
    return tuple(s.name for s in specs(cls))


def spec(cls: type, name: str) -> Spec:
    for s in specs(cls):
        if s.name == name:
            return s
    raise ValueError(f"unknown parameter {name!r}; known: {', '.join(names(cls))}")


def _get(obj: Any, name: str) -> Any:
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def value(obj: Any, name: str) -> Any:
    """The value of the parameter ``name`` (dotted) of ``obj``."""
    return _get(obj, name)


def coerce(s: Spec, value: Any) -> Any:
    """``value`` as parameter ``s``'s type, or ValueError naming it."""
    kind = s.kind
    try:
        if value is None and s.default is None:
            return None  # a budget field left to its preset
        if kind is list:
            if isinstance(value, str):
                value = value.split()
            if not isinstance(value, (list, tuple)):
                raise TypeError
            return [_scalar(s.item, v) for v in value]
        return _scalar(kind, value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {s.name!r}: cannot read {value!r} as {kind.__name__}"
                         + (f" of {s.item.__name__}" if s.item else "")) from None


def _scalar(kind: type, value: Any) -> Any:
    if kind is bool:
        if isinstance(value, str):
            if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise TypeError
            return value.lower() in ("true", "1", "yes")
        if not isinstance(value, (bool, int)):
            raise TypeError
        return bool(value)
    if kind is int and (isinstance(value, bool) or isinstance(value, float) and not value.is_integer()):
        raise TypeError
    if kind in (int, float) and isinstance(value, str) and not value.strip():
        raise TypeError
    return kind(value)


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"agent": {"lr": 1}}`` -> ``{"agent.lr": 1}``: the dotted names ROS gives nested params."""
    out: dict[str, Any] = {}
    for key, val in values.items():
        name = f"{prefix}{key}"
        if isinstance(val, Mapping):
            out.update(flatten(val, name + "."))
        else:
            out[name] = val
    return out


def nest(values: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of ``flatten``: dotted names as nested mappings (how YAML files write them)."""
    out: dict[str, Any] = {}
    for name, val in values.items():
        *parents, leaf = name.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = val
    return out


def replace(obj: Any, values: Mapping[str, Any]) -> Any:
    """``obj`` with ``values`` (dotted names or nested mappings) applied, each coerced to its
    parameter's type; an unknown name is a ValueError naming it."""
    cls = type(obj)
    flat = flatten(values)
    coerced = {name: coerce(spec(cls, name), val) for name, val in flat.items()}
    return _apply(obj, nest(coerced))


def _apply(obj: Any, nested: Mapping[str, Any]) -> Any:
    changes = {}
    for key, val in nested.items():
        if not isinstance(val, Mapping):
            changes[key] = val
            continue
        try:  # a nested dataclass that validates itself names its field; say under what
            changes[key] = _apply(getattr(obj, key), val)
        except ValueError as err:
            raise ValueError(f"{key}.{err}") from None
    return dataclasses.replace(obj, **changes)


def to_mapping(obj: Any) -> dict[str, Any]:
    """The parameters of ``obj`` as nested mappings (internal fields left out)."""
    return nest({s.name: _copy(value(obj, s.name)) for s in specs(type(obj))})


def _copy(val: Any) -> Any:
    return list(val) if isinstance(val, list) else val


def check_choices(obj: Any) -> None:
    """ValueError naming the first parameter whose value is not one of its choices."""
    for s in specs(type(obj)):
        got = value(obj, s.name)
        if s.choices and got not in s.choices:
            raise ValueError(f"{s.name}={got!r}: expected one of {', '.join(s.choices)}")


def declare(node: Any, obj: Any, only: Iterable[str] | None = None, read_only: bool = False,
            int_as_float: bool = False) -> Any:
    """Declares the parameters of ``obj`` (or those in ``only``) on ``node``, each with its
    description and ``obj``'s value as its default; returns ``obj`` with what ROS holds (the
    defaults, or what ``--ros-args -p`` / ``--params-file`` gave). ROS refuses an integer for a
    float parameter unless ``int_as_float`` (train's, whose flags and YAML take one)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    types = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
             str: Parameter.Type.STRING}
    arrays = {bool: Parameter.Type.BOOL_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
              float: Parameter.Type.DOUBLE_ARRAY, str: Parameter.Type.STRING_ARRAY}
    wanted = None if only is None else set(only)
    for s in specs(type(obj)):
        if wanted is not None and s.name not in wanted:
            continue
        current = value(obj, s.name)
        description = s.help + (f" (one of: {', '.join(s.choices)})" if s.choices else "")
        descriptor = ParameterDescriptor(description=description, read_only=read_only)
        if s.kind is list and not current:
            node.declare_parameter(s.name, arrays[s.item], descriptor)  # an empty array has no type of its own
        elif current is None:
            node.declare_parameter(s.name, types[s.kind], descriptor)  # unset (a budget left to its preset)
        else:
            # int_as_float: a float parameter also takes -p x:=10, which coerce() makes 10.0; a list
            # of strings takes a list of numbers too (-p cameras:=[1, 0] names cameras by index).
            descriptor.dynamic_typing = int_as_float and s.kind is float or s.kind is list and s.item is str
            node.declare_parameter(s.name, _copy(current), descriptor)
    return held(node, obj, only)


def held(node: Any, obj: Any, only: Iterable[str] | None = None) -> Any:
    """``obj`` with the values ``node`` holds now for the parameters ``declare`` declared (or
    those in ``only``): what ``--ros-args``, a params file or a later ``set_parameters`` gave. A
    managed node reads its parameters again so at each configure."""
    from rclpy.parameter import Parameter

    wanted = None if only is None else set(only)
    got: dict[str, Any] = {}
    for s in specs(type(obj)):
        if wanted is not None and s.name not in wanted:
            continue
        val = node.get_parameter_or(s.name, Parameter(s.name, value=None)).value
        got[s.name] = [] if val is None and s.kind is list else val
    return replace(obj, got)


def render_yaml(obj: Any, header: str) -> str:
    """A ROS params file (``/**: ros__parameters:``) of ``obj``'s values, each with its description
    as a comment; values ROS cannot type (None, an empty list) are commented out."""
    lines = [f"# {line}".rstrip() for line in header.strip().splitlines()]
    lines += ["/**:", "  ros__parameters:"]
    open_groups: list[str] = []
    for s in specs(type(obj)):
        *groups, leaf = s.name.split(".")
        while open_groups and open_groups != groups[:len(open_groups)]:
            open_groups.pop()
        for depth in range(len(open_groups), len(groups)):
            lines.append("    " + "  " * depth + f"{groups[depth]}:")
            open_groups.append(groups[depth])
        indent = "    " + "  " * len(groups)
        val = value(obj, s.name)
        text = yaml.safe_dump(val, default_flow_style=True, width=10_000).strip().removesuffix("...").strip()
        comment = s.help + (f" ({' | '.join(s.choices)})" if s.choices else "")
        if val is None or val == []:
            lines.append(f"{indent}# {leaf}:  # {comment}")
        else:
            lines.append(f"{indent}{leaf}: {text}  # {comment}")
    return "\n".join(lines) + "\n"


def read_params_file(path: str | Path) -> dict[str, Any]:
    """The parameters of a YAML file as dotted names: a plain (nested) mapping, or a ROS params
    file (``<node or /**>: ros__parameters:``). ValueError when it cannot be read."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f"cannot read config file {path}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path}: expected a mapping of parameters")
    for val in data.values():
        if isinstance(val, dict) and "ros__parameters" in val:
            data = val["ros__parameters"]
            break
    return flatten(data)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vibr_params",
                                     description="Write a node's YAML defaults from its parameter dataclass.")
    parser.add_argument("dataclass", help="module:Class, e.g. vibr_sim.node:SimParameters")
    parser.add_argument("path", type=Path, help="the YAML file to write")
    args = parser.parse_args(argv)
    module, _, name = args.dataclass.partition(":")
    cls = getattr(importlib.import_module(module), name)
    args.path.write_text(render_yaml(cls(), cls.YAML_HEADER))
    print(f"wrote {args.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
