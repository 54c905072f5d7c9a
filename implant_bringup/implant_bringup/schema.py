"""The one parameter schema of a run: the nodes' parameter specs by role, what a run-level setting sets in them,
and the params file written from them.

A node's ``PARAMETERS`` (:class:`implant_ros.managed.ParameterSpec`) are the only place a parameter, its default,
its range or its choices are written. A run reaches every one of them, as ``--set <role>.<name>=<value>`` or
under a ``<role>:`` section of a run configuration (roles: sim, perturbation, planner, recorder, bridge):

- most are the node's own and go to it as given (``planner.mixture_prob``, ``sim.resend_after``);
- some are what a run-level setting means for the nodes (:data:`RUN_SETTINGS`: ``budget`` is the planner's
  ``budget``, ``environment`` every node's): set under a role they set the run-level setting, so that the run's
  header, its metadata and every node agree;
- a few are the run's own to set (:data:`SET_BY_RUN`) and are refused with the reason.

A parameter added to a node's spec is therefore settable from a run, checked, written to params files and shown by
``implant-run --dry-run`` with no other change.
"""

from __future__ import annotations

import json
from typing import Any

from implant_ros.managed import AUTOSTART, DIAGNOSTICS_PERIOD, ParameterSpec, check_parameters

ROLES = ("sim", "perturbation", "planner", "recorder", "bridge")
NODE_NAMES = {"sim": "implant_sim", "perturbation": "implant_perturbation", "planner": "implant_planner",
              "recorder": "implant_recorder", "bridge": "implant_foxglove_bridge"}

# Run-level setting -> the node parameters it sets (role, name); the first one's spec checks the setting.
RUN_SETTINGS: dict[str, tuple[tuple[str, str], ...]] = {
    "environment": (("sim", "environment"), ("perturbation", "environment"), ("planner", "environment")),
    "seed": (("sim", "seed"), ("planner", "seed")),
    "mode": (("sim", "mode"), ("planner", "mode")),
    "real_time_factor": (("sim", "real_time_factor"), ("planner", "real_time_factor")),
    "max_episode_steps": (("sim", "max_episode_steps"),),
    "episodes": (("sim", "episodes"),),
    "markers": (("sim", "publish_markers"), ("planner", "publish_candidates")),
    **{name: (("planner", name),) for name in (
        "bundle", "method", "budget", "horizon", "gamma", "rollout_policy", "threads", "deadline_ms", "warm_start",
        "latency_compensation", "adaptive_horizon", "preempt", "numerics")},
    "compression": (("recorder", "compression"),),
}
# The perturbation node's parameters that the run's ``perturbation`` section holds (PerturbationConfig's fields).
PERTURBATION_SETTINGS = ("kind", "sigma", "threshold", "mode", "seed", "enabled")

# Node parameters the run sets itself, with the reason a run refuses them ("*": every role).
SET_BY_RUN: dict[tuple[str, str], str] = {
    ("*", "autostart"): "the run's lifecycle manager configures and activates the nodes in order",
    ("sim", "auto_reset"): "the run resets the simulator between its episodes (set episodes)",
    ("sim", "start_on_reset"): "the run activates every node, then starts its episodes with a seeded reset",
    ("recorder", "output"): "the recording is <output>/run.mcap (set output)",
    ("recorder", "run_metadata"): "the run writes it from its settings",
}

_ROLE_TITLES = {"sim": "the simulator", "perturbation": "the perturbation node", "planner": "the planner",
                "recorder": "the recorder", "bridge": "the Foxglove bridge"}


def node_specs() -> dict[str, list[ParameterSpec]]:
    """Every node's parameter specs, by role (what params files, compose files and runs are checked against)."""
    from implant_perturbation_node import perturbation_node
    from implant_planner_node import planner_node
    from implant_recording import bridge, recorder
    from implant_sim_node import sim_node

    common = [AUTOSTART, DIAGNOSTICS_PERIOD]
    return {"sim": sim_node.PARAMETERS + common, "perturbation": perturbation_node.PARAMETERS + common,
            "planner": planner_node.PARAMETERS + common, "recorder": recorder.PARAMETERS + common,
            "bridge": bridge.PARAMETERS + common}


def run_roles(config: Any) -> list[str]:
    """The roles of the nodes a run starts, in :data:`ROLES` order: the recorder where it records
    (``config.record``), the Foxglove bridge where it serves a live view (``config.foxglove``)."""
    return [role for role in ROLES if (role != "recorder" or config.record) and (role != "bridge" or config.foxglove)]


def spec_of(role: str, name: str) -> ParameterSpec:
    return next(spec for spec in node_specs()[role] if spec.name == name)


def run_setting_of(role: str, name: str) -> str | None:
    """The run-level setting that sets node parameter ``role.name``, if one does."""
    if role == "perturbation" and name in PERTURBATION_SETTINGS:
        return f"perturbation.{name}"
    return next((setting for setting, targets in RUN_SETTINGS.items() if (role, name) in targets), None)


def refusal(role: str, name: str) -> str | None:
    """Why a run does not take ``role.name`` (None: it does)."""
    reason = SET_BY_RUN.get((role, name)) or SET_BY_RUN.get(("*", name))
    if reason:
        return f"{role}.{name} is set by the run: {reason}"
    names = [spec.name for spec in node_specs()[role]]
    if name not in names:
        return f"unknown parameter {role}.{name}; {_ROLE_TITLES[role]}'s parameters: {', '.join(names)}"
    return None


def check_node_overrides(nodes: Any) -> None:
    """A run's own values of node parameters (role -> name -> value): roles, names, types and ranges.

    :raises ValueError: one line naming the first bad one, with its range or choices."""
    if not isinstance(nodes, dict):
        raise ValueError(f"nodes must be a mapping of roles ({', '.join(ROLES)}) to parameters, got {nodes!r}")
    specs = node_specs()
    for role, values in nodes.items():
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        if not isinstance(values, dict):
            raise ValueError(f"{role} must be a mapping of {_ROLE_TITLES[role]}'s parameters, got {values!r}")
        for name in values:
            setting = run_setting_of(role, name)
            if setting is not None:
                raise ValueError(f"{role}.{name} is the run's {setting}: set {setting}")
            reason = refusal(role, name)
            if reason:
                raise ValueError(reason)
        problems = check_parameters(specs[role], values, prefix=f"{role}.")
        if problems:
            raise ValueError(problems[0])


def split_sections(mapping: dict[str, Any], source: str = "") -> dict[str, Any]:
    """A run configuration mapping with its role sections resolved: a node parameter that a run-level setting
    sets becomes that setting, the others go to ``nodes``.

    :raises ValueError: for a refused or unknown parameter, a section that is not a mapping, or a run-level
        setting and its node parameter given different values in the same mapping."""
    where = f"{source}: " if source else ""
    out = {key: value for key, value in mapping.items() if key not in ROLES}
    given = out.pop("nodes", None) or {}
    if not isinstance(given, dict):
        raise ValueError(f"{where}nodes must be a mapping of roles ({', '.join(ROLES)}) to parameters, got {given!r}")
    nodes = {role: dict(values) if isinstance(values, dict) else values for role, values in given.items()}
    perturbation = {}
    for role in ROLES:
        if role not in mapping:
            continue
        section = mapping[role]
        if not isinstance(section, dict):
            if role == "perturbation":  # the run's perturbation section: its own check says what it takes
                out[role] = section
                continue
            raise ValueError(f"{where}{role} must be a mapping of {_ROLE_TITLES[role]}'s parameters, got "
                             f"{section!r}")
        for name, value in section.items():
            setting = run_setting_of(role, name)
            if setting is not None and setting.startswith("perturbation."):
                perturbation[name] = value
                continue
            if setting is not None:
                if setting in mapping and mapping[setting] != value:
                    raise ValueError(f"{where}{setting}: {mapping[setting]!r} and {role}.{name}: {value!r} say "
                                     f"different things (one is enough)")
                out[setting] = value
                continue
            reason = refusal(role, name)
            if reason:
                raise ValueError(f"{where}{reason}")
            if not isinstance(nodes.setdefault(role, {}), dict):
                raise ValueError(f"{where}nodes.{role} must be a mapping, got {nodes[role]!r}")
            nodes[role][name] = value
    if perturbation:
        out["perturbation"] = perturbation
    if nodes:
        out["nodes"] = nodes
    return out


def yaml_value(value: Any) -> str:
    """A parameter value as a ROS params file writes it (strings and lists as JSON, which YAML reads as is)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (str, list, tuple)):
        return json.dumps(list(value) if isinstance(value, tuple) else value)
    return repr(value)


def bounds_text(spec: ParameterSpec) -> str:
    bounds = []
    if spec.choices:
        bounds.append("one of " + ", ".join(c or "''" for c in spec.choices))
    if spec.accepted:
        bounds.append(spec.accepted)
    if spec.low is not None:
        bounds.append(f">= {spec.low:g}" + (f", <= {spec.high:g}" if spec.high is not None else ""))
    return f" ({'; '.join(bounds)})" if bounds else ""


def params_yaml(values: dict[str, dict[str, Any]], header: list[str]) -> str:
    """A ROS params file (``<node>: ros__parameters: ...``) of every parameter of the given roles: the given values,
    each other one at its default, each with its description and range as a comment."""
    specs = node_specs()
    lines = [f"# {line}" for line in header]
    for role, given in values.items():
        lines += [f"{NODE_NAMES[role]}:", "  ros__parameters:"]
        for spec in specs[role]:
            value = given.get(spec.name, spec.default)
            lines.append(f"    {spec.name}: {yaml_value(value)}  # {spec.description}{bounds_text(spec)}")
    return "\n".join(lines) + "\n"
