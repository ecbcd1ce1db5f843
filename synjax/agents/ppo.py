"""PPO alone: the rollout and the clipped update, pure functions of a small `PPOState`.

`init`, `rollout`, `batch` and `learn` are the steps of one update, as purejaxrl's
`_update_step`; [docs/architecture.md](../../docs/architecture.md#one-update) has the rules.
"""

from __future__ import annotations

import copy
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from synjax.agents.config import AlgorithmConfig, Hyperparams
from synjax.agents.losses import Metrics, Transition, compute_gae, make_optimizer, ppo_loss
from synjax.agents.networks import ActionSpec, ActorCritic
from synjax.data.buffer import env_state_river

RECENT_EPISODES = 100  # the paper's curve: mean over the last 100 finished episodes
PPO_METRICS = ("policy_loss", "value_loss", "entropy", "action_loss", "approx_kl", "clip_frac")


@struct.dataclass
class EpisodeStats:
    """Running episode bookkeeping of the training envs."""

    ret: jax.Array  # (n_envs,) return of the running episode
    length: jax.Array  # (n_envs,) int32
    recent_ret: jax.Array  # (RECENT_EPISODES,) ring of finished-episode returns
    recent_len: jax.Array  # (RECENT_EPISODES,)
    count: jax.Array  # int32, finished episodes so far

    @classmethod
    def zeros(cls, n_envs: int) -> EpisodeStats:
        return cls(
            ret=jnp.zeros(n_envs),
            length=jnp.zeros(n_envs, jnp.int32),
            recent_ret=jnp.zeros(RECENT_EPISODES),
            recent_len=jnp.zeros(RECENT_EPISODES),
            count=jnp.int32(0),
        )

    def step(self, reward: jax.Array, done: jax.Array) -> EpisodeStats:
        """Account one vectorised step; finished episodes enter the ring (oldest first out)."""
        ret, length = self.ret + reward, self.length + 1
        n_done = done.sum()
        rank = jnp.cumsum(done) - 1  # 0.. among this step's finished episodes
        keep = done & (rank >= n_done - RECENT_EPISODES)  # only the last 100 can fit
        slot = jnp.where(keep, (self.count + rank) % RECENT_EPISODES, RECENT_EPISODES)
        return EpisodeStats(
            ret=jnp.where(done, 0.0, ret),
            length=jnp.where(done, 0, length),
            recent_ret=self.recent_ret.at[slot].set(ret, mode="drop"),
            recent_len=self.recent_len.at[slot].set(length.astype(jnp.float32), mode="drop"),
            count=self.count + n_done.astype(jnp.int32),
        )

    def means(self) -> tuple[jax.Array, jax.Array]:
        """Mean return and length over the last (up to) 100 finished episodes; NaN if none."""
        n = jnp.minimum(self.count, RECENT_EPISODES)
        valid = jnp.arange(RECENT_EPISODES) < n
        denom = jnp.where(n > 0, n, 1)
        nan = jnp.float32(jnp.nan)
        mean_ret = jnp.where(n > 0, jnp.sum(self.recent_ret * valid) / denom, nan)
        mean_len = jnp.where(n > 0, jnp.sum(self.recent_len * valid) / denom, nan)
        return mean_ret, mean_len


@struct.dataclass
class PPOState:
    """What PPO itself carries from one update to the next."""

    params: Any  # the ActorCritic's
    opt_state: Any
    env_state: Any  # (n_envs, ...)
    obs: jax.Array  # (n_envs, *obs_shape)
    stats: EpisodeStats


class PPO:
    """PPO on `env`: the static parts (the network, the action space) and pure steps."""

    def __init__(self, config: AlgorithmConfig, env: Any, env_params: Any):
        self.config, self.env, self.env_params = config, env, env_params
        self.action_spec = ActionSpec.of(env.action_space(env_params))
        self.network = ActorCritic(self.action_spec, tuple(config.hidden), config.torso)
        self.obs_shape = tuple(env.observation_space(env_params).shape)
        limit = getattr(env_params, "max_steps_in_episode", None)
        self.episode_limit = None if limit is None else int(limit)

    def with_env_params(self, env_params: Any) -> PPO:
        """This PPO on `env_params` of the same shapes (traced, say), its static parts kept."""
        ppo = copy.copy(self)
        ppo.env_params = env_params
        return ppo

    def init(self, net_key: jax.Array, env_key: jax.Array, hp: Hyperparams) -> PPOState:
        """The network initialised from `net_key`, the `n_envs` envs reset from `env_key`."""
        c = self.config
        params = self.network.init(net_key, jnp.zeros((1, *self.obs_shape), jnp.float32))
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(env_key, c.n_envs), self.env_params
        )
        opt_state = make_optimizer(c, hp).init(params)
        return PPOState(params, opt_state, env_state, obs, EpisodeStats.zeros(c.n_envs))

    def lazy_final_obs(self) -> bool:
        """Whether rollouts use `step_lazy` and observe truncated envs' final states once per
        rollout (needs `n_steps` within the time limit: one truncation per env)."""
        if not hasattr(self.env, "step_lazy"):
            return False
        limit = self.episode_limit
        return limit is not None and self.config.n_steps <= limit

    def rollout(self, state: PPOState, key: jax.Array) -> tuple[PPOState, Transition]:
        """`n_steps` steps of the `n_envs` envs: the state after them and the trajectory,
        fields `(n_steps, n_envs)` (`river` None where the env state has none)."""
        c, env, env_params = self.config, self.env, self.env_params
        lazy = self.lazy_final_obs()
        step_envs = jax.vmap(env.step_lazy if lazy else env.step, in_axes=(0, 0, 0, None))
        zero_values = jnp.zeros((c.n_envs,), jnp.float32)  # GAE reads them only on truncation

        def one_step(carry, x):
            env_state, obs, stats, final = carry
            t, k = x
            k_act, k_env = jax.random.split(k)
            logits, value = self.network.apply(state.params, obs)
            dist = self.action_spec.distribution(logits)
            action = dist.sample(seed=k_act)
            log_prob = dist.log_prob(action)
            obs2, env_state2, reward, terminated, truncated, info = step_envs(
                jax.random.split(k_env, c.n_envs), env_state, action, env_params
            )
            if lazy:  # final values computed after the scan, from the kept final states
                final_states, final_t = final
                keep = lambda new, old: jnp.where(
                    truncated.reshape((-1,) + (1,) * (new.ndim - 1)), new, old
                )
                final = (
                    jax.tree.map(keep, info["final_state"], final_states),
                    jnp.where(truncated, t, final_t),
                )
                final_value = zero_values
            else:
                _, final_value = self.network.apply(state.params, info["final_observation"])
            reward = reward.astype(jnp.float32)
            done = jnp.logical_or(terminated, truncated)
            tr = Transition(
                obs,
                action,
                log_prob,
                value,
                reward,
                terminated,
                truncated,
                final_value,
                river=env_state_river(env_state),  # the river `obs` was observed on
            )
            return (env_state2, obs2, stats.step(reward, done), final), tr

        final = (state.env_state, jnp.full((c.n_envs,), -1, jnp.int32))
        steps = (jnp.arange(c.n_steps, dtype=jnp.int32), jax.random.split(key, c.n_steps))
        (env_state, obs, stats, final), traj = jax.lax.scan(
            one_step, (state.env_state, state.obs, state.stats, final), steps
        )
        if lazy:
            final_states, final_t = final
            final_obs = jax.vmap(env.get_obs, in_axes=(0, None))(final_states, env_params)
            _, values = self.network.apply(state.params, final_obs)
            envs = jnp.arange(c.n_envs)
            at = jnp.maximum(final_t, 0)
            filled = traj.final_value.at[at, envs].set(
                jnp.where(final_t >= 0, values, traj.final_value[at, envs])
            )
            traj = traj.replace(final_value=filled)
        return state.replace(env_state=env_state, obs=obs, stats=stats), traj

    def batch(self, state: PPOState, traj: Transition, hp: Hyperparams) -> dict[str, jax.Array]:
        """The rollout as one batch of `rollout_steps` rows, with GAE advantages and returns."""
        _, last_value = self.network.apply(state.params, state.obs)
        adv, ret = compute_gae(traj, last_value, hp.gamma, hp.gae_lambda)
        batch = {
            "obs": traj.obs,
            "action": traj.action,
            "log_prob": traj.log_prob,
            "value": traj.value,
            "advantage": adv,
            "return": ret,
        }
        rows = self.config.rollout_steps
        return jax.tree.map(lambda x: x.reshape((rows,) + x.shape[2:]), batch)

    def learn(
        self,
        state: PPOState,
        batch: dict[str, jax.Array],
        hp: Hyperparams,
        w3: jax.Array,
        key: jax.Array,
    ) -> tuple[PPOState, Metrics]:
        """`update_epochs` epochs of minibatches of the clipped loss (plus `w3` times the
        action loss where `batch` has `expert_logits`); metrics are minibatch means."""
        c = self.config
        tx = make_optimizer(c, hp)

        def minibatch_step(carry, mb):
            params, opt_state = carry
            grads, m = jax.grad(ppo_loss, has_aux=True)(params, self.network, mb, hp, w3, c)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), m

        def epoch(carry, k):
            perm = jax.random.permutation(k, c.rollout_steps)
            shape = (c.n_minibatches, c.minibatch_size)
            mbs = jax.tree.map(lambda x: x[perm].reshape(shape + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, mbs)

        (params, opt_state), m = jax.lax.scan(
            epoch, (state.params, state.opt_state), jax.random.split(key, c.update_epochs)
        )
        return state.replace(params=params, opt_state=opt_state), jax.tree.map(jnp.mean, m)
