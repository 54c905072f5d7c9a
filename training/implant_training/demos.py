"""``demos``: roll out the expert (or read recorded runs), store whole trajectories, build the paper's training set.

Demonstrations come from an expert bundle (:func:`record_demonstrations`) or from recordings of the stack
(:func:`demonstrations_from_recordings`): runs of a robot driven by whatever the user has (a teleoperator, a
classical controller, a script publishing on ``sim/commands``, an expert bundle through ``implant-run``), whose
``joint_states`` and ``sim/episode_step`` hold every state and the action applied at every step.

Stored per trajectory: full state (qpos, qvel) before each action, observation, action, true reward. The training
set follows Ho & Ermon / the paper: the first ``trajectories`` trajectories, each subsampled every ``every``
steps from a random offset (4 x 1000 / 20 = 200 pairs). Observations of any variant are rebuilt from the stored
states and actions with implant_core's ObservationModel, so confounded training sees exactly the features the
perturbation node and the planner compute.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.observations import ObservationModel


@dataclass
class Demonstrations:
    """Whole expert trajectories, concatenated; ``episode_starts`` indexes the first step of each."""

    environment: str
    qpos: np.ndarray
    qvel: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    episode_returns: np.ndarray

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, environment=np.array(self.environment), qpos=self.qpos, qvel=self.qvel,
                            observations=self.observations, actions=self.actions, rewards=self.rewards,
                            episode_starts=self.episode_starts, episode_returns=self.episode_returns)

    @classmethod
    def load(cls, path: Path, environment: str | None = None) -> Demonstrations:
        arrays = ("qpos", "qvel", "observations", "actions", "rewards", "episode_starts", "episode_returns")
        try:
            with np.load(path, allow_pickle=False) as f:
                missing = [key for key in ("environment", *arrays) if key not in f.files]
                if not missing:
                    demos = cls(str(f["environment"]), *(f[k] for k in arrays))
        except (ValueError, OSError, EOFError, zipfile.BadZipFile):
            missing = None
        if missing is None or missing:
            reason = "not a NumPy .npz archive" if missing is None else f"no {', '.join(map(repr, missing))} arrays"
            raise ValueError(f"{path} is not a demonstrations file (implant-train demos writes them): "
                             f"{reason}")
        if environment is not None and Environment.named(demos.environment).name != Environment.named(environment).name:
            raise ValueError(f"{path} holds {Environment.named(demos.environment).name} demonstrations, not "
                             f"{Environment.named(environment).name}")
        return demos

    def episode_slices(self) -> list[slice]:
        ends = list(self.episode_starts[1:]) + [len(self.actions)]
        return [slice(int(s), int(e)) for s, e in zip(self.episode_starts, ends)]

    def previous_actions(self) -> np.ndarray:
        """The action before each step (zeros at an episode's first step), for the action nuisance."""
        prev = np.zeros_like(self.actions)
        for sl in self.episode_slices():
            prev[sl.start + 1:sl.stop] = self.actions[sl.start:sl.stop - 1]
        return prev

    def training_set(self, variant: str = "plain", trajectories: int = 4, every: int = 20,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Subsampled (observation, action) pairs of the first ``trajectories`` trajectories."""
        slices = self.episode_slices()
        if len(slices) < trajectories:
            raise ValueError(f"{trajectories} trajectories requested (--trajectories), and the demonstrations hold "
                             f"{len(slices)}")
        env = Environment.named(self.environment)
        model = ObservationModel(env, variant)
        nuisance = model.nuisance(self.qvel, self.previous_actions(), "train")
        # The MjData features (Ant's contact forces) are no function of the state alone: the recorded ones.
        features = self.observations[:, env.obs_dim - env.data_dim:env.obs_dim] if env.data_dim else None
        observations = model.observe(self.qpos, self.qvel, nuisance, features)
        rng = np.random.default_rng(seed)
        index = np.concatenate([np.arange(sl.start + rng.integers(every), sl.stop, every)
                                for sl in slices[:trajectories]])
        return observations[index], self.actions[index]


def record_demonstrations(expert: ModelBundle, episodes: int, seed: int) -> Demonstrations:
    """Roll out the expert's deterministic policy for ``episodes`` seeded episodes."""
    env = Environment.named(expert.environment)
    sim = Simulation(env)
    fields: dict[str, list] = {k: [] for k in ("qpos", "qvel", "observations", "actions", "rewards")}
    starts, returns = [], []
    for episode in tqdm(range(episodes), desc=f"demos {env.name}", unit="episode"):
        obs = sim.reset(seed=seed + episode)
        starts.append(len(fields["actions"]))
        done = False
        while not done:
            action = expert.mean_action(obs).astype(np.float64)
            fields["qpos"].append(sim.qpos)
            fields["qvel"].append(sim.qvel)
            fields["observations"].append(obs)
            fields["actions"].append(action)
            result = sim.step(action)
            fields["rewards"].append(result.reward)
            obs, done = result.observation, result.terminated or result.truncated
        returns.append(sim.episode_return)
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    return Demonstrations(env.reference, **arrays, episode_starts=np.asarray(starts),
                          episode_returns=np.asarray(returns))


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def demonstrations_from_recordings(paths: list[str | Path], environment: str | None = None) -> Demonstrations:
    """The whole episodes of recorded runs (``implant-run`` recordings, MCAP) as demonstrations: each state from
    ``joint_states``, the action the simulator applied from its ``sim/episode_step`` (after the perturbation node,
    as the robot felt it), the true reward, the episode boundaries. Episodes a recording does not hold whole (cut
    by its end or its damage, a state missing) are left out.

    :param environment: the robot the recordings must be of (None: the first recording's).
    :raises ValueError: for a file that is no recording of the stack, a recording of another robot or without
        the topics it needs, or no whole episode in any of them.
    """
    from implant_recording.reader import read_recording
    from implant_ros import topics
    from implant_ros.conversions import state_from_joint_state

    env = None if environment is None else Environment.named(environment)
    fields: dict[str, list] = {k: [] for k in ("qpos", "qvel", "actions", "rewards")}
    starts: list[int] = []
    returns: list[float] = []
    dropped = 0
    for path in paths:
        recording = read_recording(path)  # BagError (a ValueError) for a file that is no ROS 2 MCAP
        steps = [m for _, m in recording.decoded_relative(topics.EPISODE_STEP)]
        states = {_stamp_ns(m): m for _, m in recording.decoded_relative(topics.JOINT_STATES)}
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
        if env.data_dim:
            raise ValueError(f"{env.name} observes MjData rows a recording does not hold: demonstrations of it come "
                             "from implant-train demos --expert")
        episodes: dict[int, list] = {}
        for m in steps:
            episodes.setdefault(int(m.episode), []).append(m)
        for messages in episodes.values():
            messages.sort(key=lambda m: int(m.step))
            first = messages[0]
            ended = messages[-1].terminated or messages[-1].truncated
            numbered = [int(m.step) for m in messages] == list(range(len(messages)))
            stamps = [_stamp_ns(m) for m in messages]
            # The state an episode ends in is not needed (no action follows it; the simulator publishes the next
            # episode's first state instead).
            if not (int(first.step) == 0 and ended and numbered and all(s in states for s in stamps[:-1])):
                dropped += 1
                continue
            pairs = [state_from_joint_state(env, states[s]) for s in stamps[:-1]]  # the state before each action
            starts.append(len(fields["actions"]))
            for (qpos, qvel), m in zip(pairs, messages[1:]):
                fields["qpos"].append(qpos)
                fields["qvel"].append(qvel)
                fields["actions"].append(np.asarray(m.action, dtype=np.float64))
                fields["rewards"].append(float(m.reward))
            returns.append(float(messages[-1].episode_return))
    if env is None or not starts:
        raise ValueError(f"no whole episode in {', '.join(map(str, paths))}"
                         f"{f' ({dropped} cut short)' if dropped else ''}")
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    observations = env.observation(arrays["qpos"], arrays["qvel"])
    if dropped:
        print(f"left out {dropped} episode(s) the recordings do not hold whole")
    return Demonstrations(env.reference, arrays["qpos"], arrays["qvel"], observations, arrays["actions"],
                          arrays["rewards"], np.asarray(starts), np.asarray(returns))
