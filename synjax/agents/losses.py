"""PPO's losses and optimiser: GAE over a rollout, SB3's clipped PPO loss with the BC action
loss, and the gradient clip + Adam that applies them. Pure functions of arrays; the trainer
that calls them is `synjax.agents.ppo.PPO`."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from synjax.agents.config import AlgorithmConfig, Hyperparams
from synjax.agents.networks import ActorCritic

Metrics = dict[str, jax.Array]


@struct.dataclass
class Transition:
    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_value: jax.Array  # value of the final observation (used on truncation)
    river: jax.Array | None = None  # int32 the river of each step's episode (a bank's), or None


def compute_gae(
    traj: Transition, last_value: jax.Array, gamma: jax.Array, lam: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """GAE over a rollout `(T, n_envs)`; returns `(advantages, returns)`, both `(T, n_envs)`.

    Termination zeroes the bootstrap. Truncation ends the episode too, but its reward gains
    `gamma * V(final_observation)` (SB3's treatment), so the time limit is not seen as death.
    """
    cut = jnp.logical_or(traj.terminated, traj.truncated)
    bootstrap = jnp.logical_and(traj.truncated, ~traj.terminated)
    reward = traj.reward + gamma * traj.final_value * bootstrap

    def backward(carry, x):
        adv_next, value_next = carry
        r, v, c = x
        not_cut = 1.0 - c.astype(jnp.float32)
        delta = r + gamma * value_next * not_cut - v
        adv = delta + gamma * lam * not_cut * adv_next
        return (adv, v), adv

    init = (jnp.zeros_like(last_value), last_value)
    _, adv = jax.lax.scan(backward, init, (reward, traj.value, cut), reverse=True)
    return adv, adv + traj.value


def ppo_loss(
    params: Any,
    network: ActorCritic,
    batch: dict[str, jax.Array],
    hp: Hyperparams,
    w3: jax.Array,
    config: AlgorithmConfig,
) -> tuple[jax.Array, Metrics]:
    """SB3's PPO loss on a minibatch, plus `w3 * H(pi_E, pi)` when `batch` has expert logits
    (the actions as `network.action_spec` describes them)."""
    logits, value = network.apply(params, batch["obs"])
    dist = network.action_spec.distribution(logits)
    log_prob = dist.log_prob(batch["action"])
    adv = batch["advantage"]
    if config.normalize_advantage:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = log_prob - batch["log_prob"]
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - hp.clip_eps, 1.0 + hp.clip_eps)
    policy_loss = -jnp.minimum(ratio * adv, clipped * adv).mean()
    if config.clip_value:
        v_clipped = batch["value"] + jnp.clip(value - batch["value"], -hp.clip_eps, hp.clip_eps)
        value_loss = jnp.maximum(
            (batch["return"] - value) ** 2, (batch["return"] - v_clipped) ** 2
        ).mean()
    else:
        value_loss = ((batch["return"] - value) ** 2).mean()
    entropy = dist.entropy().mean()
    loss = policy_loss + hp.vf_coef * value_loss - hp.ent_coef * entropy
    if "expert_logits" in batch:
        per_state = network.action_spec.cross_entropy(batch["expert_logits"], logits)
        if "action_weight" in batch:  # the per-state filter (AlgorithmConfig.action_filter)
            per_state = batch["action_weight"] * per_state
        action_loss = per_state.mean()
        loss = loss + w3 * action_loss
    else:
        action_loss = jnp.float32(0.0)
    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "action_loss": action_loss,
        "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
        "clip_frac": (jnp.abs(ratio - 1.0) > hp.clip_eps).mean(),
    }
    if "action_weight" in batch:
        metrics["action_share"] = batch["action_weight"].mean()  # states the loss applied to
    return loss, metrics


def make_optimizer(config: AlgorithmConfig, hp: Hyperparams) -> optax.GradientTransformation:
    """Gradient clip + Adam (eps 1e-5, as SB3), with optional linear LR annealing."""
    total = max(config.n_updates * config.update_epochs * config.n_minibatches, 1)
    if config.anneal_lr:
        lr = lambda count: hp.lr * (1.0 - count / total)
    else:
        lr = lambda count: hp.lr
    return optax.chain(
        optax.clip_by_global_norm(hp.max_grad_norm),
        optax.scale_by_adam(eps=1e-5),
        optax.scale_by_learning_rate(lr),
    )
