"""IMPLANT's decision-time planner (Algorithm 1 of the paper) and the baselines, without ROS.

At every control step, from the current full state s:

1. sample B first actions a_0^(i) from the imitation policy (``reward_only``: uniformly from the action bounds);
2. roll each out H steps in the planner's own copy of the *training* dynamics (a ``mujoco.batch.Batch`` of B
   simulations, never the live simulator), later actions from the rollout policy;
3. score rollout i as R^(i) = sum_{t<H} gamma^t r_phi(s_t, a_t) + gamma^H V_psi(s_H), where r_phi is the learned
   reward -log(1 - D) and V_psi the generator's critic;
4. execute a_0^(i*) with i* = argmax_i R^(i) (the lowest index on ties).

Choices, and what this implementation does:

- rollout policy after the first action: ``mean`` (the paper's default), ``sample``, ``uniform`` (random in
  the action bounds) or ``mixture`` (each rollout step, with probability ``mixture_prob`` a policy sample, else
  the mean);
- termination inside the horizon: a rollout whose state becomes terminal (the environment's own rule) keeps the
  reward of the step that reached it and gets nothing afterwards, no value bootstrap past termination;
- H = 0 means "value only": each candidate is applied for one transition and scored by V_psi(s_1) alone (the
  paper's sum would otherwise be V(s_0) for every candidate, which cannot rank them);
- actions are clipped to the action bounds before they are simulated and scored, as the simulator applies them;
- confounded bundles: rollout observations get their nuisance features as in training (the previous rollout
  action; the velocity flag of the rollout state), the current state's from the caller (the perturbation node);
- seeded: every draw of a decision comes from a generator keyed by the seed and the state
  (:func:`implant_core.seeding.state_rng`), so a decision is a function of (seed, state): the same in a direct run
  and through the nodes, whatever else the planner was asked before.

Everything is batched: one ``Batch.step`` per horizon step for all B rollouts (MuJoCo's own thread pool, which
releases the GIL; a task that observes contact forces steps one MjData per rollout on threads instead, see
:class:`RolloutDynamics`), one policy call per horizon step, and one reward call and one value call per decision.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import mujoco
import mujoco.batch
import numpy as np
from threadpoolctl import threadpool_limits

from implant_core import numerics
from implant_core.bundle import BundleError, ModelBundle
from implant_core.envs import Environment
from implant_core.networks import NUMERICS
from implant_core.observations import ObservationModel
from implant_core.seeding import PLANNER_STREAM, state_rng

METHODS = ("implant", "policy", "reward_only", "expert")
ROLLOUT_POLICIES = ("mean", "sample", "uniform", "mixture")
FALLBACKS = ("policy_mean", "best_so_far")


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner decides.

    :param method: ``implant`` (plan with the learned reward and value), ``policy`` (the bundle's mean action),
        ``reward_only`` (GAIL-Reward-Only: uniform random candidates and rollouts, scored with reward and value),
        or ``expert`` (an expert bundle's mean action).
    :param budget: B, candidate first actions (one rollout each).
    :param horizon: H, rollout steps; 0 scores each candidate by the value of the state it leads to.
    :param gamma: discount of the return estimate (None: the bundle's training discount).
    :param rollout_policy: how actions after the first are chosen (see module docstring).
    :param mixture_prob: probability of a policy sample per rollout step with ``rollout_policy='mixture'``.
    :param seed: seed of the candidate and rollout sampling.
    :param threads: threads that step the rollouts, the caller's included (0: all cores).
    :param deadline_fallback: what a decision past its deadline returns: ``policy_mean`` or ``best_so_far``.
    :param numerics: ``portable`` (the same bits on every machine) or ``native`` (faster, machine-dependent last
        bits): how the bundle's networks are evaluated (:mod:`implant_core.networks`).
    """

    method: str = "implant"
    budget: int = 20
    horizon: int = 50
    gamma: float | None = None
    rollout_policy: str = "mean"
    mixture_prob: float = 0.5
    seed: int = 0
    threads: int = 2
    deadline_fallback: str = "best_so_far"
    numerics: str = "portable"

    def validate(self) -> None:
        """:raises ValueError: naming the first bad field."""
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.budget < 1:
            raise ValueError(f"budget must be >= 1, got {self.budget}")
        if self.horizon < 0:
            raise ValueError(f"horizon must be >= 0, got {self.horizon}")
        if self.gamma is not None and not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.rollout_policy not in ROLLOUT_POLICIES:
            raise ValueError(f"rollout_policy must be one of {ROLLOUT_POLICIES}, got {self.rollout_policy!r}")
        if not 0.0 <= self.mixture_prob <= 1.0:
            raise ValueError(f"mixture_prob must be in [0, 1], got {self.mixture_prob}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if self.deadline_fallback not in FALLBACKS:
            raise ValueError(f"deadline_fallback must be one of {FALLBACKS}, got {self.deadline_fallback!r}")
        if self.numerics not in NUMERICS:
            raise ValueError(f"numerics must be one of {NUMERICS}, got {self.numerics!r}")

    @property
    def plans(self) -> bool:
        return self.method in ("implant", "reward_only")


@dataclass
class Decision:
    """One decision: the action to execute and how it was chosen."""

    action: np.ndarray
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    returns: np.ndarray = field(default_factory=lambda: np.zeros(0))
    chosen_index: int = -1
    planning_time_s: float = 0.0
    deadline_met: bool = True
    fallback: str = ""
    horizon_reached: int = 0
    simulated_steps: int = 0  # environment steps actually simulated (finished rollouts stop early)
    # The chosen candidate's actions over the horizon reached (first action included): what a warm start shifts.
    plan: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    # Each candidate's root (x, y, z) from the state over the steps simulated, (B, steps + 1, 3): what viewers draw.
    root_paths: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))


class RolloutDynamics:
    """The planner's copy of the training dynamics: B MuJoCo simulations stepped together.

    A task whose observation has no MjData rows (the planar three) steps a ``mujoco.batch.Batch``. A task that
    observes post-constraint rows (Ant's contact forces) must read them as Gymnasium does, by
    ``mj_rnePostConstraint`` on what ``mj_step`` left: a sensor would compute them at the step's first stage
    (the task integrates with RK4), and a persistent batch gives them only by copying each simulation's whole
    MjData out (``Batch.get_data``, half a megabyte for Ant) at every step. Those tasks keep one MjData per
    simulation and step them on a thread pool instead (``mj_step`` releases the GIL), each thread also running
    ``mj_rnePostConstraint`` on its own simulations. Both are bit-identical to one ``Simulation`` per rollout.
    """

    def __init__(self, env: Environment, nsim: int, threads: int) -> None:
        self.env = env
        self.nsim = nsim
        self.features = np.zeros((nsim, env.data_dim))
        self._per_simulation = env.data_dim > 0
        if not self._per_simulation:
            self.batch = mujoco.batch.Batch(env.model, nsim=nsim, nthread=threads)
            self.qpos, self.qvel = self.batch.bind("qpos"), self.batch.bind("qvel")
            self.ctrl = self.batch.bind("ctrl")
            return
        self._datas = [mujoco.MjData(env.model) for _ in range(nsim)]
        self.qpos, self.qvel = np.zeros((nsim, env.nq)), np.zeros((nsim, env.nv))
        self.ctrl = np.zeros((nsim, env.nu))
        # What each simulation copies in before its step and out after it, as (source, target) views made once:
        # a view of an MjData field is a lookup each time it is made.
        self._controls = [(self.ctrl[i], data.ctrl) for i, data in enumerate(self._datas)]
        self._results = [[(data.qpos, self.qpos[i]), (data.qvel, self.qvel[i])]
                         + [(rows, self.features[i, columns]) for rows, columns in env.data_feature_sources(data)]
                         for i, data in enumerate(self._datas)]
        workers = min(threads or os.cpu_count() or 1, nsim)
        self._pool = ThreadPoolExecutor(workers - 1, thread_name_prefix="rollouts") if workers > 1 else None
        self._workers = workers

    def restore(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put every simulation in the state (qpos, qvel), as ``Simulation.set_state`` does for one."""
        self.features[:] = 0.0
        if not self._per_simulation:
            self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
            self.qpos[:] = qpos
            self.qvel[:] = qvel
            self.batch.forward()
            return
        model = self.env.model
        for data in self._datas:
            mujoco.mj_resetData(model, data)
            data.qpos[:] = qpos
            data.qvel[:] = qvel
            mujoco.mj_forward(model, data)
        self.qpos[:] = qpos
        self.qvel[:] = qvel

    def step(self, actions: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
        """Apply ``actions`` (B, nu) for one environment step to the simulations ``ids`` (None: all); returns
        which simulations went unstable."""
        self.ctrl[:] = actions
        unstable = np.zeros(self.nsim, dtype=bool)
        if not self._per_simulation:
            try:
                self.batch.step(ids=ids, nstep=self.env.spec.frame_skip)
            except mujoco.batch.SimulationError as error:
                unstable[error.ids] = True
        else:
            ids = np.arange(self.nsim) if ids is None else np.asarray(ids)
            # The caller steps simulations too, as mujoco.batch's calls do; every thread takes the next one not yet
            # taken (one shared iterator: next() is atomic under the GIL), so a slower core takes fewer.
            pending = iter(ids.tolist())
            others = []
            try:
                for _ in range(min(self._workers, len(ids)) - 1):
                    others.append(self._pool.submit(self._step_simulations, pending, unstable))
            except RuntimeError:  # the interpreter is shutting down: the caller takes them all
                pass
            try:
                self._step_simulations(pending, unstable)
            finally:  # no worker may still be stepping when this returns, even on an error
                wait(others)
            for done in others:
                done.result()
            self.env.clip_data_features(self.features)
        unstable |= ~(np.isfinite(self.qpos).all(axis=1) & np.isfinite(self.qvel).all(axis=1))
        return unstable

    def _step_simulations(self, pending: Iterator[int], unstable: np.ndarray) -> None:
        model, frame_skip = self.env.model, self.env.spec.frame_skip
        post_constraint = self.env.needs_post_constraint
        for i in pending:
            data = self._datas[i]
            source, target = self._controls[i]
            target[:] = source
            try:
                mujoco.mj_step(model, data, nstep=frame_skip)
            except mujoco.FatalError:
                unstable[i] = True
                continue
            if post_constraint:
                mujoco.mj_rnePostConstraint(model, data)
            for source, target in self._results[i]:
                target[:] = source


class Planner:
    """Chooses actions for one environment from one model bundle.

    :param bundle: the trained agent (``implant``/``reward_only`` need its reward and value).
    :param config: method and planning parameters.
    """

    def __init__(self, bundle: ModelBundle, config: PlannerConfig | None = None) -> None:
        self.config = config or PlannerConfig()
        self.config.validate()
        self.bundle = bundle
        bundle.use_numerics(self.config.numerics)
        self.env = Environment.named(bundle.environment)
        self.obs_model = ObservationModel(self.env, bundle.variant)
        self.gamma = bundle.gamma if self.config.gamma is None else self.config.gamma
        if self.config.method == "expert" and bundle.kind != "expert":
            raise BundleError(f"method expert runs an expert bundle, not a {bundle.kind} one (method policy runs "
                              f"its policy)")
        if self.config.plans and (bundle.reward is None or bundle.value is None):
            raise BundleError(f"method {self.config.method} needs a bundle with a learned reward and value "
                              f"function; the {bundle.kind} bundle has neither")
        self.dynamics = RolloutDynamics(self.env, self.config.budget, self.config.threads) \
            if self.config.plans else None
        # Spinning OpenBLAS worker threads steal the core MuJoCo's second thread needs; the MLPs here are too
        # small to gain from BLAS threads anyway.
        self._blas_limit = threadpool_limits(limits=1, user_api="blas")

    # ------------------------------------------------------------------ the decision
    def decide(self, qpos: np.ndarray, qvel: np.ndarray, nuisance: np.ndarray | None = None,
               deadline_s: float | None = None, *, features: np.ndarray | None = None, horizon: int | None = None,
               nominal: np.ndarray | None = None, should_stop: Callable[[], bool] | None = None,
               started_at: float | None = None) -> Decision:
        """Choose the action for the full state (qpos, qvel).

        With only the first three arguments this is the paper's Algorithm 1 (what lockstep runs and sweeps use);
        the keyword arguments are for planning in real time (:mod:`implant_core.realtime`).

        :param nuisance: the current observation's nuisance features (confounded bundles only).
        :param features: the state's MjData features, for a task that observes them (Ant's contact forces:
            :meth:`Simulation.data_features`).
        :param deadline_s: seconds the decision may take (from ``started_at``); past it the planner stops and
            falls back.
        :param horizon: rollout steps of this decision (None: the configured H).
        :param nominal: a warm start, (L, nu) actions: candidate 0 follows them for its first L steps instead of
            the policy (the other candidates are drawn as usual).
        :param should_stop: checked after every horizon step; True stops the plan as a deadline does (a newer state
            preempts the plan in progress).
        :param started_at: ``time.perf_counter()`` at which the deadline's clock started (default: now).
        """
        start = time.perf_counter() if started_at is None else started_at
        if not self.config.plans:
            action = self.policy_action(qpos, qvel, nuisance, features)
            return Decision(action=action, planning_time_s=time.perf_counter() - start, plan=action[None])
        obs0 = self.obs_model.observe(qpos, qvel, nuisance, features)
        rng = state_rng(self.config.seed, PLANNER_STREAM, qpos, qvel)
        deadline = None if deadline_s is None else start + deadline_s
        decision = self._plan(qpos, qvel, obs0, rng, deadline, self.config.horizon if horizon is None else horizon,
                              nominal, should_stop)
        finished = time.perf_counter()
        decision.planning_time_s = finished - start
        # The last rollout step and the scoring can run past the deadline too.
        decision.deadline_met = decision.deadline_met and (deadline is None or finished <= deadline)
        return decision

    def policy_action(self, qpos: np.ndarray, qvel: np.ndarray, nuisance: np.ndarray | None = None,
                      features: np.ndarray | None = None) -> np.ndarray:
        """The policy's mean action for the state, clipped (what ``policy`` decides; a millisecond, not a plan)."""
        obs0 = self.obs_model.observe(qpos, qvel, nuisance, features)
        return self.env.clip_action(self.bundle.mean_action(obs0).astype(np.float64))

    def _first_actions(self, obs0: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        budget = self.config.budget
        if self.config.method == "reward_only":
            return rng.uniform(self.env.action_low, self.env.action_high, (budget, self.env.nu))
        return self.bundle.sample_action(np.broadcast_to(obs0, (budget, obs0.shape[-1])), rng)

    def _rollout_actions(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        kind = "uniform" if self.config.method == "reward_only" else self.config.rollout_policy
        if kind == "uniform":
            return rng.uniform(self.env.action_low, self.env.action_high, (len(obs), self.env.nu))
        if kind == "mean":
            return self.bundle.mean_action(obs)
        samples = self.bundle.sample_action(obs, rng)
        if kind == "sample":
            return samples
        use_sample = rng.random(len(obs)) < self.config.mixture_prob
        return np.where(use_sample[:, None], samples, self.bundle.mean_action(obs))

    def _observe(self, qpos: np.ndarray, qvel: np.ndarray, previous_action: np.ndarray,
                 features: np.ndarray) -> np.ndarray:
        nuisance = self.obs_model.nuisance(qvel, previous_action, "train")
        return self.obs_model.observe(qpos, qvel, nuisance, features)

    def _plan(self, qpos: np.ndarray, qvel: np.ndarray, obs0: np.ndarray, rng: np.random.Generator,
              deadline: float | None, horizon: int, nominal: np.ndarray | None,
              should_stop: Callable[[], bool] | None) -> Decision:
        env = self.env
        budget = self.config.budget
        dynamics = self.dynamics
        assert dynamics is not None
        dynamics.restore(qpos, qvel)

        candidates = env.clip_action(self._first_actions(obs0, rng).astype(np.float64))
        if nominal is not None and len(nominal):
            candidates[0] = env.clip_action(nominal[0])
        obs = np.broadcast_to(obs0, (budget, obs0.shape[-1]))
        alive = np.ones(budget, dtype=bool)
        # Rewards are scored in one call after the rollouts: keep each step's inputs and who was alive.
        step_obs, step_actions, step_alive = [], [], []
        roots = [np.broadcast_to(env.root_position(qpos), (budget, 3))]
        action = candidates
        steps = max(horizon, 1)
        simulated = 0
        for t in range(steps):
            if t > 0:
                action = env.clip_action(self._rollout_actions(obs, rng).astype(np.float64))
                if nominal is not None and t < len(nominal):
                    action[0] = env.clip_action(nominal[t])
            step_obs.append(obs)
            step_actions.append(action)
            step_alive.append(alive.copy())
            # Finished rollouts are not stepped again: their scores no longer change.
            simulated += int(alive.sum())
            unstable = dynamics.step(action, None if alive.all() else np.flatnonzero(alive).astype(np.int32))
            next_qpos, next_qvel = dynamics.qpos.copy(), dynamics.qvel.copy()
            roots.append(env.root_position(next_qpos))
            obs = self._observe(next_qpos, next_qvel, action, dynamics.features)
            # The step that reaches a terminal state keeps its reward; nothing is added after it.
            alive &= ~(env.terminated(next_qpos, next_qvel) | unstable)
            if not alive.any():
                break
            if t + 1 < steps:
                if deadline is not None and time.perf_counter() > deadline:
                    late = self._late(candidates, obs0, step_obs, step_actions, step_alive, obs, alive, t + 1)
                    late.simulated_steps, late.root_paths = simulated, np.stack(roots, axis=1)
                    return late
                if should_stop is not None and should_stop():
                    late = self._late(candidates, obs0, step_obs, step_actions, step_alive, obs, alive, t + 1)
                    late.simulated_steps, late.deadline_met, late.fallback = simulated, True, "preempted"
                    late.root_paths = np.stack(roots, axis=1)
                    return late

        returns = self._score(step_obs, step_actions, step_alive, obs, alive, horizon)
        best = int(np.argmax(returns))
        return Decision(action=candidates[best], candidates=candidates, returns=returns, chosen_index=best,
                        horizon_reached=horizon, simulated_steps=simulated, plan=_plan_of(step_actions, best),
                        root_paths=np.stack(roots, axis=1))

    def _score(self, step_obs, step_actions, step_alive, final_obs, final_alive, horizon: int) -> np.ndarray:
        """sum_{t<H} gamma^t r(s_t, a_t) [alive] + gamma^H V(s_H) [alive]; H = 0 scores V(s_1) alone."""
        gamma = self.gamma
        budget = len(final_alive)
        values = self.bundle.state_value(final_obs).astype(np.float64)
        if horizon == 0:
            return np.where(final_alive, values, 0.0)
        obs = np.concatenate(step_obs)
        rewards = self.bundle.learned_reward(obs, np.concatenate(step_actions)).astype(np.float64)
        rewards = rewards.reshape(len(step_obs), budget) * np.stack(step_alive)
        discounts = numerics.powers(gamma, len(step_obs) + 1)
        # Summed over steps in order (a GEMV's order depends on the BLAS kernel).
        return (discounts[:-1, None] * rewards).sum(axis=0) + discounts[-1] * np.where(final_alive, values, 0.0)

    def _late(self, candidates, obs0, step_obs, step_actions, step_alive, obs, alive, reached: int) -> Decision:
        if self.config.deadline_fallback == "best_so_far":
            returns = self._score(step_obs, step_actions, step_alive, obs, alive, reached)
            best = int(np.argmax(returns))
            return Decision(action=candidates[best], candidates=candidates, returns=returns, chosen_index=best,
                            deadline_met=False, fallback="best_so_far", horizon_reached=reached,
                            plan=_plan_of(step_actions, best))
        action = self.env.clip_action(self.bundle.mean_action(obs0).astype(np.float64))
        return Decision(action=action, candidates=candidates, deadline_met=False, fallback="policy_mean",
                        horizon_reached=reached)


def _plan_of(step_actions: list[np.ndarray], index: int) -> np.ndarray:
    return np.stack([actions[index] for actions in step_actions])
