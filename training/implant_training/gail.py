"""``gail``: Generative Adversarial Imitation Learning with a TRPO generator (sb3-contrib), as in the paper.

Read top to bottom:

1. Observations are normalised with the demonstrations' statistics (fixed for the whole run, stored in the
   bundle), so the policy, the critic and the discriminator all see the same normalised observation.
2. The discriminator D(s, a) = sigmoid(logit) is a 2x100 tanh MLP that tells expert pairs (label 1) from
   generator pairs (label 0), trained with binary cross-entropy minus 0.01 x the Bernoulli entropy of its output.
3. The generator's environment reward is replaced by r(s, a) = -log(1 - D(s, a)) = softplus(logit).
4. TRPO (Table 5 of the paper: batch, max KL, CG steps/damping, critic steps, lambda, gamma) runs ``generator_steps``
   updates per discriminator update. Its critic, trained on the discriminator reward, is the value function V(s)
   IMPLANT bootstraps with.
5. ``--expert-noise SIGMA`` adds fresh N(0, SIGMA^2) noise to the expert observations and actions at every
   discriminator update (GAIL-Expert-Noise).

Checkpoints (every ``checkpoint_every`` steps) hold the TRPO policy, its optimiser and the discriminator as state
dicts (``torch.load(weights_only=True)``); an interrupted run resumes from the last one.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper
from torch import nn

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment
from implant_core.gym_env import ImplantEnv
from implant_core.networks import ObservationNormalizer
from implant_training.bc import normalizer_for
from implant_training.common import (
    CsvLog,
    ProgressCallback,
    Stopwatch,
    atomic_save,
    claim_run_directory,
    set_torch_threads,
)
from implant_training.configs import GailConfig
from implant_training.export import bundle, linears, mlp_from_linears, policy_from_sb3_actor_critic

_RESUMABLE = {"total_steps", "checkpoint_every", "threads", "n_envs"}


class Discriminator(nn.Module):
    """D(s, a) logits over normalised observations and actions."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int = 100) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim + action_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden),
                                 nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=-1)).squeeze(-1)

    def reward(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """-log(1 - D) = softplus(logit), the generator's reward."""
        with torch.no_grad():
            logits = self(torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(action, dtype=torch.float32))
        return nn.functional.softplus(logits).numpy()


def discriminator_loss(disc: Discriminator, expert_obs, expert_act, policy_obs, policy_act,
                       entropy_coef: float) -> tuple[torch.Tensor, dict[str, float]]:
    """BCE (expert = 1, generator = 0) minus the entropy bonus; also the accuracies on each side."""
    expert_logits, policy_logits = disc(expert_obs, expert_act), disc(policy_obs, policy_act)
    logits = torch.cat([expert_logits, policy_logits])
    labels = torch.cat([torch.ones_like(expert_logits), torch.zeros_like(policy_logits)])
    bce = nn.functional.binary_cross_entropy_with_logits(logits, labels)
    p = torch.sigmoid(logits)
    entropy = -(p * nn.functional.logsigmoid(logits) + (1 - p) * nn.functional.logsigmoid(-logits)).mean()
    stats = {"disc_loss": bce.item(), "expert_accuracy": (expert_logits > 0).float().mean().item(),
             "generator_accuracy": (policy_logits < 0).float().mean().item()}
    return bce - entropy_coef * entropy, stats


class NormalizeObservation(gym.ObservationWrapper):
    """Fixed normalisation with the expert statistics (float32, as the policy consumes it)."""

    def __init__(self, env: gym.Env, normalizer: ObservationNormalizer) -> None:
        super().__init__(env)
        self.normalizer = normalizer
        shape = env.observation_space.shape
        self.observation_space = gym.spaces.Box(-normalizer.clip, normalizer.clip, shape, dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return self.normalizer(observation)


class DiscriminatorReward(VecEnvWrapper):
    """Replaces the environment reward by the discriminator's; the true reward goes to ``info['true_reward']``."""

    def __init__(self, venv, disc: Discriminator) -> None:
        super().__init__(venv)
        self.disc = disc
        self._obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None
        self.episode_returns: list[float] = []
        self._running = np.zeros(venv.num_envs)

    def reset(self) -> np.ndarray:
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions
        self.venv.step_async(actions)

    def step_wait(self):
        obs, true_reward, dones, infos = self.venv.step_wait()
        clipped = np.clip(self._actions, self.action_space.low, self.action_space.high)
        reward = self.disc.reward(self._obs, clipped)
        self._running += true_reward
        for i, info in enumerate(infos):
            info["true_reward"] = float(true_reward[i])
            if dones[i]:
                self.episode_returns.append(float(self._running[i]))
                self._running[i] = 0.0
        self._obs = obs
        return obs, reward.astype(np.float32), dones, infos


class DiscriminatorUpdate(BaseCallback):
    """After every ``generator_steps`` rollouts: train D on that rollout against expert pairs; log; checkpoint."""

    def __init__(self, trainer: GailTrainer) -> None:
        super().__init__()
        self.trainer = trainer

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        t = self.trainer
        t.rollouts += 1
        buffer = self.model.rollout_buffer
        obs = buffer.observations.reshape(-1, buffer.obs_shape[0])
        actions = np.clip(buffer.actions.reshape(-1, buffer.action_dim), -1.0, 1.0)
        stats = {}
        if t.rollouts % t.config.generator_steps == 0:
            for _ in range(t.config.discriminator_steps):
                stats = t.update_discriminator(obs, actions)
        returns = t.reward_env.episode_returns[-10:]
        t.log.write(step=self.model.num_timesteps, true_return=round(float(np.mean(returns)), 2) if returns else "",
                    disc_reward=round(float(buffer.rewards.mean()), 4), wall_time_s=round(t.stopwatch.elapsed, 1),
                    **{k: round(v, 4) for k, v in stats.items()})
        if self.model.num_timesteps - t.last_checkpoint >= t.config.checkpoint_every:
            t.save_checkpoint()


class GailTrainer:
    """Owns the TRPO generator, the discriminator and the expert data of one GAIL run."""

    def __init__(self, config: GailConfig, expert_obs: np.ndarray, expert_actions: np.ndarray, out: Path) -> None:
        set_torch_threads(config.threads)
        torch.manual_seed(config.seed)
        self.config, self.out = config, out
        self.env = Environment(config.env)
        self.normalizer = normalizer_for(expert_obs)
        self.expert_obs_raw = expert_obs.astype(np.float64)
        self.expert_actions = expert_actions.astype(np.float32)
        self.rng = np.random.default_rng(config.seed)
        self.disc = Discriminator(expert_obs.shape[1], self.env.nu, config.hidden)
        self.disc_optimizer = torch.optim.Adam(self.disc.parameters(), lr=config.discriminator_learning_rate)

        def make_env() -> gym.Env:
            return NormalizeObservation(ImplantEnv(config.env, config.variant), self.normalizer)

        hp = config.trpo_kwargs()
        if config.n_envs < 1 or hp["n_steps"] % config.n_envs:
            raise ValueError(f"n_envs ({config.n_envs}) must divide the TRPO batch ({hp['n_steps']} steps)")
        self.reward_env = DiscriminatorReward(DummyVecEnv([make_env] * config.n_envs), self.disc)
        self.model = TRPO(
            "MlpPolicy", self.reward_env, learning_rate=config.critic_learning_rate,
            n_steps=hp["n_steps"] // config.n_envs,
            batch_size=config.critic_batch_size, gamma=hp["gamma"], gae_lambda=hp["gae_lambda"],
            cg_max_steps=config.cg_max_steps, cg_damping=hp["cg_damping"], n_critic_updates=hp["n_critic_updates"],
            target_kl=config.target_kl, seed=config.seed, device="cpu", verbose=0,
            policy_kwargs={"net_arch": {"pi": [config.hidden] * 2, "vf": [config.hidden] * 2},
                           "activation_fn": nn.Tanh},
        )
        self.log = CsvLog(out / "learning_curve.csv",
                          ["step", "true_return", "disc_reward", "disc_loss", "expert_accuracy",
                           "generator_accuracy", "wall_time_s"])
        self.rollouts = 0
        self.last_checkpoint = 0
        self.stopwatch = Stopwatch()

    def expert_batch(self, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        index = self.rng.integers(len(self.expert_actions), size=size)
        obs, actions = self.expert_obs_raw[index], self.expert_actions[index]
        if self.config.expert_noise > 0:
            sigma = self.config.expert_noise
            obs = obs + self.rng.normal(0.0, sigma, obs.shape)
            actions = actions + self.rng.normal(0.0, sigma, actions.shape).astype(np.float32)
        return torch.as_tensor(self.normalizer(obs)), torch.as_tensor(actions, dtype=torch.float32)

    def update_discriminator(self, policy_obs: np.ndarray, policy_actions: np.ndarray) -> dict[str, float]:
        """One pass over the generator's rollout in minibatches, each against as many expert pairs."""
        size = self.config.discriminator_batch_size
        order = self.rng.permutation(len(policy_obs))
        stats: dict[str, float] = {}
        for start in range(0, len(order), size):
            index = order[start:start + size]
            expert_obs, expert_act = self.expert_batch(len(index))
            loss, stats = discriminator_loss(
                self.disc, expert_obs, expert_act, torch.as_tensor(policy_obs[index], dtype=torch.float32),
                torch.as_tensor(policy_actions[index], dtype=torch.float32), self.config.discriminator_entropy)
            self.disc_optimizer.zero_grad()
            loss.backward()
            self.disc_optimizer.step()
        return stats

    # -------------------------------------------------------------- checkpoints
    def save_checkpoint(self) -> None:
        state = {"policy": self.model.policy.state_dict(),
                 "policy_optimizer": self.model.policy.optimizer.state_dict(),
                 "discriminator": self.disc.state_dict(), "disc_optimizer": self.disc_optimizer.state_dict(),
                 "num_timesteps": torch.tensor(self.model.num_timesteps), "rollouts": torch.tensor(self.rollouts),
                 "wall_time": torch.tensor(self.stopwatch.elapsed)}
        atomic_save(self.out / "checkpoint.pt", lambda p: torch.save(state, p))
        self.last_checkpoint = self.model.num_timesteps

    def load_checkpoint(self) -> bool:
        path = self.out / "checkpoint.pt"
        if not path.exists():
            return False
        state = torch.load(path, weights_only=True)
        self.model.policy.load_state_dict(state["policy"])
        self.model.policy.optimizer.load_state_dict(state["policy_optimizer"])
        self.disc.load_state_dict(state["discriminator"])
        self.disc_optimizer.load_state_dict(state["disc_optimizer"])
        self.model.num_timesteps = int(state["num_timesteps"])
        self.rollouts = int(state["rollouts"])
        self.last_checkpoint = self.model.num_timesteps
        self.stopwatch = Stopwatch(float(state["wall_time"]))
        return True

    def train(self) -> None:
        remaining = self.config.total_steps - self.model.num_timesteps
        if remaining <= 0:
            return
        callbacks = CallbackList([ProgressCallback(self.config.total_steps, f"GAIL {self.config.env}"),
                                  DiscriminatorUpdate(self)])
        self.model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=False)
        self.save_checkpoint()

    def export(self, kind: str, card: dict) -> ModelBundle:
        policy, value = policy_from_sb3_actor_critic(self.model.policy, self.env)
        reward = mlp_from_linears(linears(self.disc.net), "tanh")
        return bundle(self.env, kind, policy, self.normalizer, reward, value, self.config.variant,
                      gamma=self.config.trpo_kwargs()["gamma"], card=card)


def train_gail(config: GailConfig, expert_obs: np.ndarray, expert_actions: np.ndarray, out: Path) -> GailTrainer:
    """Train (or resume) a GAIL run in ``out``."""
    claim_run_directory(out, asdict(config), _RESUMABLE)
    trainer = GailTrainer(config, expert_obs, expert_actions, out)
    if trainer.load_checkpoint():
        print(f"resuming {out} from step {trainer.model.num_timesteps}")
    trainer.train()
    return trainer
