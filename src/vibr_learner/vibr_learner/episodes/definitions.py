"""Message definitions as rosbag2 stores them in ``ros2msg`` schemas, read from the ``.msg``
files installed under ``AMENT_PREFIX_PATH`` (no ROS imported)."""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path

_SEPARATOR = "=" * 80
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})


def _msg_file(type_name: str) -> Path:
    pkg, _, name = _split_type(type_name)
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"no {pkg}/msg/{name}.msg under AMENT_PREFIX_PATH ({':'.join(prefixes) or 'unset'}); "
                            "source ros_ws/env.bash or a ROS installation")


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, "msg", Type)."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], "msg", parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise ValueError(f"not a message type name: {type_name!r}")


def _field_types(text: str, pkg: str) -> list[str]:
    """The non-primitive field types (``pkg/Type``) that a ``.msg`` text uses, in order."""
    found: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        elif "/" not in base:
            base = f"{pkg}/{base}"
        else:
            bpkg, _, bname = _split_type(base)
            base = f"{bpkg}/{bname}"
        if base not in found:
            found.append(base)
    return found


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full definition of ``type_name`` as rosbag2 stores it in a ``ros2msg`` schema.

    The type's own ``.msg`` text, then every type it depends on (depth first, each once) after
    an ``=====`` separator line and a ``MSG: pkg/Type`` line.
    """
    pkg, _, name = _split_type(type_name)
    main = _msg_file(type_name).read_text()
    parts = [main.rstrip("\n")]
    seen = {f"{pkg}/{name}"}
    queue = _field_types(main, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_pkg = dep.split("/")[0]
        text = _msg_file(dep).read_text()
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue = _field_types(text, dep_pkg) + queue
    return "\n".join(parts) + "\n"

def normal_type(name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    pkg, _, base = _split_type(name)
    return f"{pkg}/msg/{base}"

