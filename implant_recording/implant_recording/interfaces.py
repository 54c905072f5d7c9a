"""Installed ROS interface definitions: message classes, rosbag2 ``ros2msg`` schemas, type hashes, QoS text.

Everything the recorder needs to write any message type generically, found from the type name alone.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import sys
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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


# rosbag2_cpp's LocalMessageDefinitionSource: a field's type is the first word of a line; an unqualified one belongs
# to the package of the file it appears in. Dependencies are named as the field spells them ("std_msgs/Header"),
# which is the name Foxglove's parser matches a field against.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PACKAGE_TYPENAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$")
_PRIMITIVE_TYPES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
                    "uint32", "int64", "uint64", "string"}


def _msg_dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name not in _PRIMITIVE_TYPES:
            found.add(name if "/" in name else f"{package}/{name}")
    return sorted(found)  # rosbag2 keeps them in a std::set


def _msg_text(type_name: str) -> tuple[str, str]:
    match = _PACKAGE_TYPENAME.match(type_name)
    if match is None:
        raise ValueError(f"{type_name!r} is not a message type name (pkg/msg/Type or pkg/Type)")
    package, name = match.groups()
    return package, _definition_file(f"{package}/msg/{name}", ".msg").read_text()


@functools.cache
def ros2msg_schema(type_name: str) -> str:
    """The ``ros2msg`` schema text exactly as rosbag2 writes it: the type's .msg text, then, depth first, each
    dependency's after a line of 80 ``=`` and ``MSG: pkg/Type`` (the name as the field spells it)."""
    seen: set[str] = set()

    def append(name: str) -> str:
        package, text = _msg_text(name)
        for dependency in _msg_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                text += f"\n{SCHEMA_SEPARATOR}\nMSG: {dependency}\n" + append(dependency)
        return text

    message_class(type_name)  # a clear error for a type that is not installed
    return append(type_name)


@functools.cache
def type_hash(type_name: str) -> str:
    """The RIHS01 hash of a type, as rosbag2 stores it in ``topic_type_hash``."""
    data = json.loads(_definition_file(type_name, ".json").read_text())
    for entry in data["type_hashes"]:
        if entry["type_name"] == type_name:
            return entry["hash_string"]
    raise ValueError(f"no type hash for {type_name}")


def subscription_qos(offered: list[QoSProfile], depth: int = 1000) -> QoSProfile:
    """A subscription that matches every publisher of a topic, as rosbag2 picks one: reliable and transient-local
    only where every publisher offers it (a reliable subscription does not match a best-effort publisher)."""
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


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
