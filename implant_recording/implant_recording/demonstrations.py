"""Demonstrations from recordings: the whole episodes of recorded runs of the stack as a demonstrations file.

A user's demonstrations are runs of their robot driven by whatever they have (a teleoperator, a classical
controller, a script publishing on ``sim/commands``, an expert bundle through ``implant-run``), recorded by this
stack: ``joint_states`` (with ``sim/state_complement`` for a floating base and observed MjData rows) holds every
state and ``sim/episode_step`` the action the simulator applied at every step.
``implant-train demos --from-bag`` reaches :func:`demonstrations_from_recordings` through the
``implant.demonstration_readers`` entry point this package registers (training does not import ROS).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from implant_core.demonstrations import Demonstrations
from implant_core.envs import Environment
from implant_recording.reader import read_recording
from implant_ros import topics
from implant_ros.conversions import features_from_complement, ns_from_time, state_from_messages
from implant_ros.state_assembly import needs_complement


def demonstrations_from_recordings(paths: list[str | Path], environment: str | None = None) -> Demonstrations:
    """The whole episodes of recorded runs (MCAP) as demonstrations: each state from ``joint_states`` (and its
    ``sim/state_complement`` where the robot has one: a floating base, Ant's contact forces), the action
    the simulator applied from its ``sim/episode_step`` (after the perturbation node, as the robot felt it), the
    true reward, the episode boundaries. Episodes a recording does not hold whole (cut by its end or its damage, a
    state missing) are left out, and said so.

    :param environment: the robot the recordings must be of (None: the first recording's).
    :raises ValueError: for a file that is no recording of the stack, a recording of another robot or without
        the topics it needs, or no whole episode in any of them.
    """
    env = None if environment is None else Environment.named(environment)
    fields: dict[str, list] = {k: [] for k in ("qpos", "qvel", "features", "actions", "rewards")}
    starts: list[int] = []
    returns: list[float] = []
    dropped = 0
    for path in paths:
        recording = read_recording(path)  # BagError (a ValueError) for a file that is no ROS 2 MCAP
        steps = [m for _, m in recording.decoded_relative(topics.EPISODE_STEP)]
        states = {ns_from_time(m.header.stamp): m for _, m in recording.decoded_relative(topics.JOINT_STATES)}
        if not steps or not states:
            missing = [t for t, there in ((topics.EPISODE_STEP, steps), (topics.JOINT_STATES, states)) if not there]
            raise ValueError(f"{path}: no {' or '.join(missing)} messages: demonstrations need the simulator's "
                             "states and the actions it applied (record the run with implant-run)")
        name = recording.run_metadata().get("environment") or steps[0].environment
        try:
            recorded = Environment.named(name)
        except ValueError as error:
            raise ValueError(f"{path} is a recording of {name!r}, which this process cannot load ({error}): give "
                             "its task file (--env path/to/task.yaml)") from None
        if env is None:
            env = recorded
        elif recorded.name != env.name:
            raise ValueError(f"{path} is a recording of {recorded.name}, not {env.name}")
        complements = {ns_from_time(m.header.stamp): m for _, m in recording.decoded_relative(topics.STATE_COMPLEMENT)}
        if needs_complement(env) and not complements:
            raise ValueError(f"{path}: no {topics.STATE_COMPLEMENT} messages: {env.name}'s states need them (its "
                             "floating base to the bit, the MjData rows it observes)")
        episodes: dict[int, list] = {}
        for m in steps:
            episodes.setdefault(int(m.episode), []).append(m)
        for messages in episodes.values():
            messages.sort(key=lambda m: int(m.step))
            ended = messages[-1].terminated or messages[-1].truncated
            numbered = [int(m.step) for m in messages] == list(range(len(messages)))
            stamps = [ns_from_time(m.header.stamp) for m in messages]
            # The state an episode ends in is not needed (no action follows it), and not published: the simulator
            # publishes the next episode's first state instead.
            whole = all(s in states and (s in complements or not needs_complement(env)) for s in stamps[:-1])
            if not (ended and numbered and len(messages) > 1 and whole):
                dropped += 1
                continue
            try:
                pairs = [state_from_messages(env, states[stamp], complement=complements.get(stamp))
                         for stamp in stamps[:-1]]
                features = [features_from_complement(env, complements[stamp]) if env.data_dim else np.zeros(0)
                            for stamp in stamps[:-1]]
            except ValueError as error:
                raise ValueError(f"{path}: episode {int(messages[0].episode)}: {error}") from None
            starts.append(len(fields["actions"]))
            for (qpos, qvel), data, m in zip(pairs, features, messages[1:]):  # each state, the action after it
                fields["features"].append(data)
                fields["qpos"].append(qpos)
                fields["qvel"].append(qvel)
                fields["actions"].append(np.asarray(m.action, dtype=np.float64))
                fields["rewards"].append(float(m.reward))
            returns.append(float(messages[-1].episode_return))
    if env is None or not starts:
        raise ValueError(f"no whole episode in {', '.join(map(str, paths))}"
                         f"{f' ({dropped} cut short)' if dropped else ''}")
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    if dropped:
        print(f"left out {dropped} episode(s) the recordings do not hold whole")
    observations = env.observation(arrays["qpos"], arrays["qvel"], arrays["features"] if env.data_dim else None)
    return Demonstrations(env.reference, arrays["qpos"], arrays["qvel"], observations, arrays["actions"],
                          arrays["rewards"], np.asarray(starts), np.asarray(returns))
