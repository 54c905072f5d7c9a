"""Installed ROS interface definitions: message classes, rosbag2 ``ros2msg`` schemas, type hashes, QoS text.

Everything the recorder needs to write any message type generically, found from the type name alone.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import sys
from pathlib import Path

from rclpy.qos import QoSProfile
from rosidl_parser.definition import AbstractNestedType, NamespacedType

SCHEMA_SEPARATOR = "=" * 80


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``.

    :raises ValueError: for a name that is not an installed message type.
    """
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"{type_name!r} is not a message type name (pkg/msg/Type)")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"message type {type_name} is not installed") from None


def _share_directories() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in prefixes + [sys.prefix]]


def _definition_file(type_name: str, suffix: str) -> Path:
    package, _, name = type_name.split("/")
    for share in _share_directories():
        candidate = share / package / "msg" / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    raise ValueError(f"no installed definition {package}/msg/{name}{suffix} (looked in AMENT_PREFIX_PATH and "
                     f"{sys.prefix})")


def _nested_types(cls: type) -> list[str]:
    names = []
    for slot in cls.SLOT_TYPES:
        while isinstance(slot, AbstractNestedType):
            slot = slot.value_type
        if isinstance(slot, NamespacedType):
            names.append("/".join(slot.namespaces + [slot.name]))
    return names


@functools.cache
def ros2msg_schema(type_name: str) -> str:
    """The rosbag2-style ``ros2msg`` schema: the type's .msg text, then every nested type's, each after a line of
    80 ``=`` and ``MSG: pkg/msg/Type``."""
    parts = [_definition_file(type_name, ".msg").read_text()]
    seen, queue = {type_name}, list(_nested_types(message_class(type_name)))
    while queue:
        nested = queue.pop(0)
        if nested in seen:
            continue
        seen.add(nested)
        parts.append(f"{SCHEMA_SEPARATOR}\nMSG: {nested}\n{_definition_file(nested, '.msg').read_text()}")
        queue.extend(_nested_types(message_class(nested)))
    return "\n".join(p.rstrip("\n") for p in parts) + "\n"


@functools.cache
def type_hash(type_name: str) -> str:
    """The RIHS01 hash of a type, as rosbag2 stores it in ``topic_type_hash``."""
    data = json.loads(_definition_file(type_name, ".json").read_text())
    for entry in data["type_hashes"]:
        if entry["type_name"] == type_name:
            return entry["hash_string"]
    raise ValueError(f"no type hash for {type_name}")


def _duration(d) -> dict:
    ns = d.nanoseconds
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_yaml(profiles: list[QoSProfile]) -> str:
    """``offered_qos_profiles`` in rosbag2's version-9 YAML form (policies by lower-case name)."""
    lines = []
    for q in profiles:
        lines += [f"- history: {q.history.name.lower()}", f"  depth: {q.depth}",
                  f"  reliability: {q.reliability.name.lower()}", f"  durability: {q.durability.name.lower()}"]
        for key in ("deadline", "lifespan"):
            d = _duration(getattr(q, key))
            lines += [f"  {key}:", f"    sec: {d['sec']}", f"    nsec: {d['nsec']}"]
        d = _duration(q.liveliness_lease_duration)
        lines += [f"  liveliness: {q.liveliness.name.lower()}", "  liveliness_lease_duration:", f"    sec: {d['sec']}",
                  f"    nsec: {d['nsec']}",
                  f"  avoid_ros_namespace_conventions: {str(q.avoid_ros_namespace_conventions).lower()}"]
    return "\n".join(lines) + ("\n" if lines else "[]\n")
