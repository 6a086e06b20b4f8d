"""The rsl-rl VecEnv: simulation + task + action interface, with episodes, noise, pushes and history.

One control step (50 Hz):
  action (N, A) -> joint targets -> sim.step -> task.advance -> rewards, terminations
  -> reset finished envs -> pushes -> observations (p_t noisy and clean, history of p).

The task decides what is observed, rewarded and terminated; the env owns everything
that is the same for every task. History semantics: the history group at time t holds
[p_{t-H}, ..., p_{t-1}] (oldest first); p_t itself is its own group.
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
from tensordict import TensorDict
from torch import Tensor

from hmpzoo import distributed
from hmpzoo.assets import g1
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.random import EnvRandom
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.observations import PROPRIO_DIM, History, add_noise, noise_scale, proprio_clean


class Task(Protocol):
    """What a task adds to the env. Every method is batched over all envs or the given `env_ids`.

    A task that keeps state a resumed training run needs (the tracking task's adaptive sampler) also has
    `state_dict() -> dict[str, Tensor]` and `load_state_dict(state)`; the env saves it with the training state.
    """

    episode_length_s: float

    def bind(self, env: LocomotionEnv) -> None:
        """Called once by the env: allocate per-env buffers on env.device."""

    def reset(self, env_ids: Tensor) -> tuple[Tensor, Tensor]:
        """Choose new episodes for `env_ids` (n,): initial qpos (n, 36), qvel (n, 35)."""

    def advance(self) -> None:
        """After the physics step: move commands / reference time forward."""

    def rewards(self) -> dict[str, Tensor]:
        """Weighted reward terms, each (N,), already multiplied by weight and dt."""

    def terminated(self) -> Tensor:
        """(N,) bool, the episode failed."""

    def truncated(self) -> Tensor:
        """(N,) bool, the episode ran out (time or reference), not a failure."""

    def observations(self, p_noisy: Tensor, p_clean: Tensor) -> dict[str, Tensor]:
        """Task groups added to {proprio, history}: e.g. `command` (N, 64), `critic` (N, D)."""


class ActionInterface(Protocol):
    """Maps policy actions to joint position targets (joint space, or HMP codes)."""

    num_actions: int

    def targets(self, actions: Tensor, env: LocomotionEnv) -> Tensor:
        """actions (N, num_actions) -> joint targets (N, 29) rad; also sets env.joint_action (N, 29)."""

    def reset(self, env_ids: Tensor) -> None: ...


class JointPositionAction:
    """target = q_nom + scale * a, with the per-motor scales of g1.ACTION_SCALE."""

    num_actions = g1.NUM_JOINTS

    def __init__(self, device: torch.device | str) -> None:
        self.nominal = torch.tensor(g1.NOMINAL_JOINT_POS, device=device)
        self.scale = torch.tensor(g1.ACTION_SCALE, device=device)

    def targets(self, actions: Tensor, env: LocomotionEnv) -> Tensor:
        # a copy: resets zero env.joint_action in place, and `actions` is the tensor PPO stores afterwards
        env.joint_action = actions.clone()
        return self.nominal + self.scale * actions

    def reset(self, env_ids: Tensor) -> None:
        pass


class LocomotionEnv:
    """An rsl-rl `VecEnv` over a batched G1 simulation (duck-typed: rsl-rl checks no base class)."""

    def __init__(
        self,
        sim: Sim,
        task: Task,
        randomization: RandomizationSpec,
        noise: NoiseSpec,
        action: ActionInterface | None = None,
        history_length: int = 10,
        seed: int = 0,
        env_offset: int | None = None,
        per_env_streams: bool = True,
    ) -> None:
        """Random draws (`hmpzoo.envs.random`): with `per_env_streams` env i draws from the stream of global env
        `env_offset + i` of `seed` (None: this rank's offset under torchrun, 0 alone), the same whatever the
        batch: what evaluation needs. Without, the batch shares one stream: one kernel a draw instead of ~30,
        what training uses on the GPU."""
        self.sim, self.task = sim, task
        self.num_envs, self.device = sim.num_envs, sim.device
        self.randomization, self.noise = randomization, noise
        self.action = action or JointPositionAction(self.device)
        self.num_actions = self.action.num_actions
        self.dt = sim.spec.control_dt
        self.max_episode_length = math.ceil(task.episode_length_s / self.dt)
        self.cfg: dict = {}
        n = self.num_envs
        offset = distributed.env_offset(n) if env_offset is None else env_offset
        self.rng = EnvRandom(seed, n, self.device, offset, per_env=per_env_streams)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=self.device)
        self.joint_action = torch.zeros(n, g1.NUM_JOINTS, device=self.device)  # a_t in joint space
        self.prev_joint_action = torch.zeros_like(self.joint_action)
        self.history = History(n, history_length, PROPRIO_DIM, self.device)
        self._noise_scale = noise_scale(noise, self.device)
        self._push_timer = torch.zeros(n, device=self.device)
        self._timeout_offset = torch.zeros(n, dtype=torch.long, device=self.device)  # see desynchronize_timeouts
        # (N, 4) foot friction and torso COM offset (m, body frame): privileged critic input
        self.physics_params = torch.tensor([[g1.FOOT_FRICTION, 0.0, 0.0, 0.0]], device=self.device).repeat(n, 1)
        self._term_names: list[str] | None = None  # the task's reward terms, in the order of _episode_sums
        self._episode_sums: Tensor | None = None  # (N, K) each term summed over the current episode
        self._ids = torch.arange(n, device=self.device)
        task.bind(self)
        self._reset_envs(self._ids)
        self._obs = self._observe()

    # --- rsl-rl VecEnv -------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: Tensor) -> tuple[TensorDict, Tensor, Tensor, dict]:
        self.prev_joint_action = self.joint_action
        targets = self.action.targets(actions, self)
        self.sim.step(targets)
        self.episode_length_buf += 1
        self.task.advance()

        terms = self.task.rewards()
        stacked = torch.stack(list(terms.values()), -1)  # (N, K)
        reward = stacked.sum(-1)
        if self._episode_sums is None:
            self._term_names, self._episode_sums = list(terms), torch.zeros_like(stacked)
        self._episode_sums += stacked
        terminated = self.task.terminated() | self.sim.nan_reset
        truncated = self.task.truncated() | (self.episode_length_buf + self._timeout_offset >= self.max_episode_length)
        done = terminated | truncated
        extras: dict = {"time_outs": truncated & ~terminated, "log": {}}
        done_ids = done.nonzero().squeeze(-1)
        if done_ids.numel() > 0:
            extras["log"] = self._episode_log(done_ids)
            self._reset_envs(done_ids)
        self._push()
        self._obs = self._observe()
        return self._obs, reward, done, extras

    def desynchronize_timeouts(self) -> None:
        """Spread the envs' first time-outs over the episode length (rsl-rl's init_at_random_ep_len).

        Envs built together would otherwise all time out on the same step, episode after episode. Only the
        time limit of each env's current episode moves; its length and reward bookkeeping stay true.
        """
        self._timeout_offset = self.rng.all().randint(self.max_episode_length)

    # --- training state --------------------------------------------------------------
    def state_dict(self) -> dict[str, Tensor]:
        """What a resumed training run carries over: the task's state as `task.<name>` (empty if it keeps none)."""
        task_state = getattr(self.task, "state_dict", None)
        return {f"task.{k}": v for k, v in (task_state() if task_state else {}).items()}

    def load_state_dict(self, state: dict[str, Tensor], strict: bool = True) -> None:
        own = self.state_dict()
        if strict and set(state) != set(own):
            raise KeyError(f"env state: saved {sorted(state)}, this env keeps {sorted(own)}")
        if own:
            self.task.load_state_dict({k.removeprefix("task."): v.to(self.device) for k, v in state.items()})

    # --- internals -----------------------------------------------------------------
    def _reset_envs(self, env_ids: Tensor) -> None:
        qpos, qvel = self.task.reset(env_ids)
        first_push_s = self._draw_episode(env_ids)
        self.sim.reset(env_ids, qpos, qvel)
        self.episode_length_buf[env_ids] = 0
        self._timeout_offset[env_ids] = 0
        self.joint_action[env_ids] = 0.0
        self.prev_joint_action[env_ids] = 0.0
        self.history.reset(env_ids)
        self.action.reset(env_ids)
        self._push_timer[env_ids] = first_push_s

    def _draw_episode(self, env_ids: Tensor) -> Tensor:
        """One draw for the envs starting an episode: with randomization on, their foot friction, torso COM
        offset and encoder biases (applied here); and the time of their first push, returned (n,) s."""
        r = self.randomization
        ranges = [r.push.interval_s]
        if r.enabled:
            ranges += [r.foot_friction, *r.torso_com_offset, *[(-r.encoder_bias, r.encoder_bias)] * g1.NUM_JOINTS]
        u = self.rng.draws(env_ids).uniform(*zip(*ranges, strict=True))
        if r.enabled:
            friction, offset = u[:, 1], u[:, 2:5]
            self.sim.set_foot_friction(env_ids, friction)
            self.sim.set_com_offset(env_ids, g1.ANCHOR_BODY, offset)
            self.physics_params[env_ids] = u[:, 1:5]
            self.sim.set_encoder_bias(env_ids, u[:, 5:])
        return u[:, 0]

    def _push(self) -> None:
        p = self.randomization.push
        if not (self.randomization.enabled and p.enabled):
            return
        self._push_timer -= self.dt
        ids = (self._push_timer <= 0).nonzero().squeeze(-1)
        if ids.numel() == 0:
            return
        lim = (p.lin_vel_xy, p.lin_vel_xy, p.lin_vel_z, p.ang_vel, p.ang_vel, p.ang_vel)
        u = self.rng.draws(ids).uniform((*(-x for x in lim), p.interval_s[0]), (*lim, p.interval_s[1]))  # (n, 7)
        self.sim.kick(ids, u[:, :6])
        self._push_timer[ids] = u[:, 6]

    def _observe(self) -> TensorDict:
        p_clean = proprio_clean(self.sim, self.joint_action)
        p = p_clean
        if self.noise.enabled:
            p = add_noise(p_clean, self._noise_scale, self.rng.all().rand(p_clean.shape[-1]))
        groups = {"proprio": p, "history": self.history.get(), **self.task.observations(p, p_clean)}
        self.history.push(p)
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    def _episode_log(self, ids: Tensor) -> dict[str, Tensor]:
        """Means over the episodes ending now: each reward term per second of episode, and the length (s)."""
        length_s = self.episode_length_buf[ids].float() * self.dt
        log = {}
        if self._episode_sums is not None:
            per_s = (self._episode_sums[ids] / length_s.clamp(min=self.dt).unsqueeze(-1)).mean(0)  # (K,)
            log = {f"Episode_Reward/{k}": per_s[i] for i, k in enumerate(self._term_names)}
            self._episode_sums[ids] = 0.0
        log["Episode/length_s"] = length_s.mean()
        return log
