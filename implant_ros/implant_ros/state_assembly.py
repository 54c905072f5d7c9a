"""A simulator state put together from the messages that carry it, matched by stamp.

``joint_states`` carries the slide and hinge joints; a floating base (to the bit) and the MjData rows a task
observes come on ``sim/state_complement`` with the same stamp; a confounded bundle also needs the state's
``perturbation/nuisance`` features. The planner and the perturbation node keep a :class:`StateAssembler` and take
the newest state once all of its parts are in (the parts travel on separate topics, in any order).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from implant_core.envs import Environment
from implant_ros.conversions import features_from_complement, state_from_messages

JOINT_STATES, COMPLEMENT, NUISANCE = "joint_states", "state_complement", "nuisance"


def needs_complement(env: Environment) -> bool:
    """Whether a state of ``env`` needs its ``sim/state_complement`` beside joint_states."""
    return bool(env.free_joints or env.data_dim)


@dataclass
class AssembledState:
    """One stamp's state: (qpos, qvel), the observed MjData rows (None where the task observes none), the
    nuisance features (None where not needed) and when its joint_states arrived (``time.perf_counter``)."""

    stamp: int
    qpos: np.ndarray
    qvel: np.ndarray
    features: np.ndarray | None
    nuisance: np.ndarray | None
    received_at: float | None


class StateAssembler:
    """Parts of states by stamp, until the newest state is whole.

    :param env: the robot (which parts its state needs).
    :param needs_nuisance: whether a state also waits for its nuisance features.
    :param keep: stamps kept at most (the oldest dropped first): parts of states nobody completes do not pile up.
    """

    def __init__(self, env: Environment, needs_nuisance: bool = False, keep: int = 64) -> None:
        self.env = env
        self.needs = {JOINT_STATES} | ({COMPLEMENT} if needs_complement(env) else set()) \
            | ({NUISANCE} if needs_nuisance else set())
        self.keep = keep
        self.parts: dict[int, dict[str, Any]] = {}
        self.received_at: dict[int, float] = {}
        self.taken: int | None = None  # the newest stamp handed out

    def has(self, stamp: int, part: str = JOINT_STATES) -> bool:
        return part in self.parts.get(stamp, {})

    def add(self, stamp: int, part: str, value: Any, received_at: float | None = None) -> None:
        """A part of the state of ``stamp`` (a message, or the nuisance features as an array)."""
        if part not in self.needs or stamp == self.taken:
            return
        if part == JOINT_STATES and self.taken is not None and stamp < self.taken:
            self.forget()  # stamps only grow: a simulator started again
        self.parts.setdefault(stamp, {})[part] = value
        if received_at is not None:
            self.received_at[stamp] = received_at
        while len(self.parts) > self.keep:
            oldest = min(self.parts)
            self.parts.pop(oldest)
            self.received_at.pop(oldest, None)

    def take_newest(self) -> AssembledState | None:
        """The newest state with a joint_states, once every part of it is in (then it and everything older are
        dropped); None while it waits for a part. Only the newest is worth answering: older ones were superseded.

        :raises ValueError: when the messages do not hold a valid state (the stamp is dropped, newer ones kept).
        """
        stamps = [s for s, parts in self.parts.items() if JOINT_STATES in parts]
        if not stamps:
            return None
        stamp = max(stamps)
        parts = self.parts[stamp]
        if not self.needs <= parts.keys():
            return None
        received_at = self.received_at.get(stamp)
        self.parts = {s: v for s, v in self.parts.items() if s > stamp}
        self.received_at = {s: v for s, v in self.received_at.items() if s > stamp}
        self.taken = stamp
        complement = parts.get(COMPLEMENT)
        qpos, qvel = state_from_messages(self.env, parts[JOINT_STATES], complement=complement)
        features = features_from_complement(self.env, complement) if self.env.data_dim else None
        return AssembledState(stamp, qpos, qvel, features, parts.get(NUISANCE), received_at)

    def forget(self) -> None:
        """Drop every part (a new run)."""
        self.parts, self.received_at, self.taken = {}, {}, None
