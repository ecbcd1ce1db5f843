"""PPO pieces against NumPy (GAE, the loss, episode bookkeeping), chunking, and short learning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from gymnax.environments import environment, spaces

import synjax
from synjax.agents.config import TrainConfig
from synjax.agents.losses import Transition, compute_gae, ppo_loss
from synjax.agents.networks import ActionSpec, ActorCritic
from synjax.agents.ppo import PPO_METRICS, RECENT_EPISODES, EpisodeStats
from synjax.agents.trainer import make_train
from synjax.envs.state_obs import StateObsEnv


# ------------------------------------------------------------------------------------ GAE
def np_gae(reward, value, term, trunc, final_value, last_value, gamma, lam):
    T = reward.shape[0]
    adv = np.zeros_like(reward, dtype=np.float64)
    next_adv = np.zeros(reward.shape[1:])
    next_v = np.asarray(last_value, np.float64)
    for t in reversed(range(T)):
        cut = term[t] | trunc[t]
        r = reward[t] + gamma * final_value[t] * (trunc[t] & ~term[t])
        delta = r + gamma * next_v * (1 - cut) - value[t]
        adv[t] = delta + gamma * lam * (1 - cut) * next_adv
        next_adv, next_v = adv[t], value[t]
    return adv, adv + value


def make_traj(rng, T, n, p_term=0.1, p_trunc=0.1):
    f = lambda *s: rng.normal(size=s).astype(np.float32)
    term = rng.random((T, n)) < p_term
    trunc = rng.random((T, n)) < p_trunc  # some steps both terminated and truncated
    return dict(
        reward=f(T, n), value=f(T, n), terminated=term, truncated=trunc, final_value=f(T, n)
    )


def to_transition(d):
    T, n = d["reward"].shape
    z = jnp.zeros((T, n))
    return Transition(
        obs=z,
        action=z,
        log_prob=z,
        value=jnp.asarray(d["value"]),
        reward=jnp.asarray(d["reward"]),
        terminated=jnp.asarray(d["terminated"]),
        truncated=jnp.asarray(d["truncated"]),
        final_value=jnp.asarray(d["final_value"]),
    )


gae_jit = jax.jit(compute_gae)


@pytest.mark.parametrize("seed,gamma,lam", [(0, 0.99, 0.95), (1, 0.9, 1.0), (2, 0.5, 0.0)])
def test_gae_matches_numpy_loop(seed, gamma, lam):
    rng = np.random.default_rng(seed)
    d = make_traj(rng, 37, 6)
    last = rng.normal(size=6).astype(np.float32)
    adv, ret = gae_jit(to_transition(d), jnp.asarray(last), jnp.float32(gamma), jnp.float32(lam))
    e_adv, e_ret = np_gae(
        d["reward"], d["value"], d["terminated"], d["truncated"], d["final_value"], last, gamma, lam
    )
    assert adv.shape == ret.shape == (37, 6)
    np.testing.assert_allclose(np.asarray(adv), e_adv, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(ret), e_ret, rtol=1e-4, atol=1e-4)


def test_gae_by_hand():
    # One env, 3 steps, truncated at step 1 (not terminated), terminated at step 2.
    g = 0.9
    d = dict(
        reward=np.array([[1.0], [2.0], [3.0]], np.float32),
        value=np.array([[0.5], [0.25], [0.125]], np.float32),
        terminated=np.array([[False], [False], [True]]),
        truncated=np.array([[False], [True], [False]]),
        final_value=np.array([[7.0], [10.0], [99.0]], np.float32),
    )
    adv, ret = gae_jit(to_transition(d), jnp.array([42.0]), jnp.float32(g), jnp.float32(1.0))
    # Step 2: terminated -> return 3 (no bootstrap from final_value or last_value).
    # Step 1: truncated -> 2 + 0.9 * V(final obs) = 11 (not the next step's value).
    # Step 0: 1 + 0.9 * 11 = 10.9 (lambda 1: the discounted return up to the cut).
    np.testing.assert_allclose(np.asarray(ret)[:, 0], [10.9, 11.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(adv)[:, 0], [10.4, 10.75, 2.875], rtol=1e-6)


# ------------------------------------------------------------------------------ PPO loss
def np_log_softmax(x):
    x = np.asarray(x, np.float64)
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))


def np_branches(x, dims):
    return np.split(x, np.cumsum(dims)[:-1], axis=-1)


def np_ppo_loss(logits, value, batch, dims, multi, c: TrainConfig):
    lp, ent = 0.0, 0.0
    acts = batch["action"] if multi else batch["action"][:, None]
    for i, part in enumerate(np_branches(logits, dims)):
        ls = np_log_softmax(part)
        lp = lp + ls[np.arange(len(ls)), acts[:, i]]
        ent = ent - (np.exp(ls) * ls).sum(-1)
    adv = batch["advantage"].astype(np.float64)
    if c.normalize_advantage:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = np.exp(lp - batch["log_prob"])
    clipped = np.clip(ratio, 1 - c.clip_eps, 1 + c.clip_eps)
    pl = -np.minimum(ratio * adv, clipped * adv).mean()
    if c.clip_value:
        vc = batch["value"] + np.clip(value - batch["value"], -c.clip_eps, c.clip_eps)
        vl = np.maximum((batch["return"] - value) ** 2, (batch["return"] - vc) ** 2).mean()
    else:
        vl = ((batch["return"] - value) ** 2).mean()
    H = ent.mean()
    return pl + c.vf_coef * vl - c.ent_coef * H, pl, vl, H, ratio


def np_ce(target, logits, dims):
    total = 0.0
    for t, lg in zip(np_branches(target, dims), np_branches(logits, dims), strict=True):
        total = total - (np.exp(np_log_softmax(t)) * np_log_softmax(lg)).sum(-1)
    return total


@pytest.mark.parametrize(
    "dims,multi,normalize,clip_value",
    [((5,), False, True, False), ((5,), False, False, True), ((2, 5), True, True, True)],
)
def test_ppo_loss_matches_numpy(dims, multi, normalize, clip_value):
    B, D = 32, 7
    rng = np.random.default_rng(0)
    c = TrainConfig(
        normalize_advantage=normalize,
        clip_value=clip_value,
        clip_eps=0.1,
        ent_coef=0.03,
        vf_coef=0.7,
    )
    hp = c.hyperparams()
    net = ActorCritic(ActionSpec(dims, multi), (16,))
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, D)))
    # Larger policy weights so ratios leave the clip range.
    params = jax.tree.map(lambda x: x * 30.0, params)
    obs = rng.normal(size=(B, D)).astype(np.float32)
    if multi:
        action = np.stack([rng.integers(0, n, B) for n in dims], -1).astype(np.int32)
    else:
        action = rng.integers(0, dims[0], B).astype(np.int32)
    logits, value = (np.asarray(x, np.float64) for x in net.apply(params, jnp.asarray(obs)))
    batch = dict(
        obs=obs,
        action=action,
        log_prob=rng.normal(-1.7, 0.5, B).astype(np.float32),
        value=(value + rng.normal(0, 0.3, B)).astype(np.float32),
        advantage=rng.normal(0.5, 2.0, B).astype(np.float32),
        **{"return": (value + rng.normal(0, 1.0, B)).astype(np.float32)},
    )
    loss_fn = jax.jit(ppo_loss, static_argnums=(1, 5))
    jb = {k: jnp.asarray(v) for k, v in batch.items()}
    loss, m = loss_fn(params, net, jb, hp, jnp.float32(0.37), c)
    e_loss, pl, vl, H, ratio = np_ppo_loss(logits, value, batch, dims, multi, c)
    assert np.mean(np.abs(ratio - 1) > 0.1) > 0.2  # the clip is exercised
    tol = dict(rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(float(m["policy_loss"]), pl, **tol)
    np.testing.assert_allclose(float(m["value_loss"]), vl, **tol)
    np.testing.assert_allclose(float(m["entropy"]), H, **tol)
    np.testing.assert_allclose(float(loss), e_loss, **tol)
    np.testing.assert_allclose(float(m["clip_frac"]), np.mean(np.abs(ratio - 1) > 0.1), atol=1e-6)
    assert float(m["action_loss"]) == 0.0

    # With expert logits, the loss grows by exactly w3 * H(pi_E, pi).
    expert = rng.normal(0, 2, (B, sum(dims))).astype(np.float32)
    jb["expert_logits"] = jnp.asarray(expert)
    for w3 in (0.0, 0.37, 1.0):
        loss2, m2 = loss_fn(params, net, jb, hp, jnp.float32(w3), c)
        ce = np_ce(expert, logits, dims).mean()
        np.testing.assert_allclose(float(m2["action_loss"]), ce, rtol=1e-4)
        np.testing.assert_allclose(float(loss2) - float(loss), w3 * ce, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(float(m2["policy_loss"]), float(m["policy_loss"]), rtol=1e-6)


# --------------------------------------------------------------------------- EpisodeStats
@pytest.mark.parametrize("n_envs", [7, 150])
def test_episode_stats_ring_matches_numpy(n_envs):
    rng = np.random.default_rng(n_envs)
    step = jax.jit(EpisodeStats.step)
    means = jax.jit(EpisodeStats.means)
    s = EpisodeStats.zeros(n_envs)
    assert np.isnan(np.asarray(means(s))).all()  # NaN before any episode ends
    ret, length, finished, finished_len = np.zeros(n_envs), np.zeros(n_envs), [], []
    for t in range(60):
        p = [0.0, 0.05, 0.5, 1.0][t % 4]
        done = rng.random(n_envs) < p
        reward = rng.normal(size=n_envs).astype(np.float32)
        s = step(s, jnp.asarray(reward), jnp.asarray(done))
        ret += reward
        length += 1
        finished += list(ret[done])
        finished_len += list(length[done])
        ret[done], length[done] = 0.0, 0
        assert int(s.count) == len(finished)
        np.testing.assert_allclose(np.asarray(s.ret), ret, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(s.length), length)
        # The ring: the i-th finished episode sits in slot i % 100 (last writer wins).
        ring = np.zeros(RECENT_EPISODES)
        ring_len = np.zeros(RECENT_EPISODES)
        for i, (r, n) in enumerate(zip(finished, finished_len, strict=True)):
            ring[i % RECENT_EPISODES], ring_len[i % RECENT_EPISODES] = r, n
        np.testing.assert_allclose(np.asarray(s.recent_ret), ring, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(s.recent_len), ring_len)
        mr, ml = (float(x) for x in means(s))
        if finished:
            np.testing.assert_allclose(
                mr, np.mean(finished[-RECENT_EPISODES:]), rtol=1e-4, atol=1e-4
            )
            np.testing.assert_allclose(ml, np.mean(finished_len[-RECENT_EPISODES:]), rtol=1e-5)
        else:
            assert np.isnan(mr) and np.isnan(ml)
    assert len(finished) > RECENT_EPISODES


# ---------------------------------------------------------------- trainer: chunks, learning
def small_ppo_config(**kw) -> TrainConfig:
    base = dict(
        env_id="CliffCircular-v0",
        method="ppo",
        total_steps=2048,
        n_envs=8,
        rollout_steps=256,
        minibatch_size=64,
        update_epochs=2,
        n_eval_episodes=4,
        eval_interval=512,
    )
    base.update(kw)
    return TrainConfig(**base)


def test_chunked_run_equals_whole_program():
    c = small_ppo_config()
    env, env_params = synjax.make(c.env_id)
    trainer = make_train(c, env, env_params)
    key = jax.random.PRNGKey(3)
    carry_full, m_full = jax.jit(trainer)(key)  # one lane, without the lane axis
    carry = jax.jit(jax.vmap(trainer.init))(key[None])  # a lane axis of one
    hp = c.hyperparams().broadcast(1)
    run4 = jax.jit(lambda cr, start: trainer.run(cr, hp, 4, start=start))
    carry, m1 = run4(carry, 0)
    carry, m2 = run4(carry, 4)
    m_chunks = jax.tree.map(lambda a, b: np.concatenate([a, b])[:, 0], m1, m2)
    assert set(m_full) == set(m_chunks)
    for k in m_full:
        np.testing.assert_array_equal(np.asarray(m_full[k]), m_chunks[k], err_msg=k)
    for a, b in zip(jax.tree.leaves(carry_full), jax.tree.leaves(carry), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[0])
    assert int(carry.update[0]) == c.n_updates == 8
    # Updates past config.n_updates leave the carry unchanged and report NaN metrics.
    carry_past, m_past = run4(carry, 8)
    assert all(np.isnan(np.asarray(v)).all() for v in m_past.values())
    for a, b in zip(jax.tree.leaves(carry_past), jax.tree.leaves(carry), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(m_full["env_steps"]), 256 * np.arange(1, 9))
    # eval_interval=512: evaluations at every second update only.
    ev = np.asarray(m_full["eval_return"])
    assert np.isfinite(ev[1::2]).all() and np.isnan(ev[0::2]).all()
    # PPO alone (test_synergy.py's PPO checks, in its slow set): no expert, no dataset, w3 0,
    # finite losses and parameters.
    assert carry_full.synergy.expert_params is None and carry_full.synergy.dataset is None
    assert (np.asarray(m_full["w3"]) == 0).all() and (np.asarray(m_full["action_loss"]) == 0).all()
    assert np.isnan(np.asarray(m_full["expert_eval_return"])).all()
    assert (np.asarray(m_full["params_finite"]) == 1).all()
    for k in PPO_METRICS:
        assert np.isfinite(np.asarray(m_full[k])).all(), k


def _learning_run(env_id, total_steps, seed=0):
    c = TrainConfig(
        env_id=env_id,
        method="ppo",
        total_steps=total_steps,
        n_envs=8,
        rollout_steps=1024,
        minibatch_size=64,
        update_epochs=10,
        eval_interval=0,
    )
    env, env_params = synjax.make(env_id)
    _, m = jax.jit(make_train(c, env, env_params))(jax.random.PRNGKey(seed))
    return np.asarray(m["mean_return"])


# CartPole is gymnax's, not this project's: CliffCircular's learning test below is CI's; this
# cross-check on a standard env runs with the slow set (CI time).
@pytest.mark.slow
def test_ppo_learns_cartpole():
    r = _learning_run("CartPole-v1", 30 * 1024)
    assert np.isfinite(r).all()
    assert r[-1] > 2 * r[0], r


def test_ppo_learns_cliff_circular():
    # 30 updates: from about -97 to -15 on this machine, well past the +30 asked (60 updates,
    # twice the training, reached about 0); the longer run below is the slow set's.
    r = _learning_run("CliffCircular-v0", 30 * 1024)
    assert np.isfinite(r).all()
    assert r[-1] > r[0] + 30, r


@pytest.mark.slow
def test_ppo_cliff_circular_longer():
    # The paper's PPO length (100k steps): well past a random policy (about -97).
    r = _learning_run("CliffCircular-v0", 100 * 1024, seed=1)
    assert r[-1] > -20, r


@struct.dataclass
class _DriftState(environment.EnvState):
    pos: jax.Array
    time: int


class _Drift(StateObsEnv):
    """A walk on a line: left/right, -1 and the end beyond +-3, else -0.1 |pos|; time limit 6.

    Its episodes often reach the limit, so rollouts see many truncations.
    """

    @property
    def default_params(self):
        return environment.EnvParams(max_steps_in_episode=6)

    def action_space(self, params=None):
        return spaces.Discrete(2)

    def observation_space(self, params=None):
        return spaces.Box(-10.0, 10.0, (3,), jnp.float32)

    def transition(self, key, state, action, params):
        pos = state.pos + 2.0 * action - 1.0
        terminated = jnp.abs(pos) > 3
        reward = jnp.where(terminated, -1.0, -0.1 * jnp.abs(pos))
        return _DriftState(pos=pos, time=state.time + 1), reward, terminated, {}

    def reset_state(self, key, params=None):
        return _DriftState(pos=jax.random.randint(key, (), -1, 2).astype(jnp.float32), time=0)

    def get_obs(self, state, params=None, key=None):
        return jnp.stack([state.pos, jnp.sin(state.pos), state.time / 6.0]).astype(jnp.float32)


def test_lazy_final_observation_equals_eager():
    """Rollouts with `step_lazy` (final observations computed once per rollout from the kept
    final states) equal those with gymnax's `step` and its `final_observation`: the same
    carry after each rollout and the same transitions, final values included where an episode
    was truncated (the only steps where GAE reads them). The rollout is all that the two paths
    do differently, so they train alike."""
    c = small_ppo_config(
        env_id="drift",
        n_envs=4,
        rollout_steps=16,
        minibatch_size=8,
        total_steps=256,
        eval_interval=0,
    )
    env = _Drift()
    lazy = make_train(c, env, env.default_params)
    eager = make_train(c, env, env.default_params)
    eager.ppo.lazy_final_obs = lambda: False
    assert lazy.ppo.lazy_final_obs() and c.n_steps == 4
    key = jax.random.PRNGKey(5)
    # Truncations happen, and the values of their final observations reach the trajectory.
    rollout = jax.jit(lambda t, cr, k: t.ppo.rollout(cr, k), static_argnums=0)
    carry, n_trunc = jax.jit(lazy.init)(key).ppo, 0
    for i in range(6):  # successive rollouts from the same carry on both paths
        (next_l, tl), (next_e, te) = (
            rollout(t, carry, jax.random.PRNGKey(i)) for t in (lazy, eager)
        )
        for a, b in zip(jax.tree.leaves(next_l), jax.tree.leaves(next_e), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        for field in ("obs", "action", "log_prob", "value", "reward", "terminated", "truncated"):
            np.testing.assert_array_equal(
                np.asarray(getattr(tl, field)), np.asarray(getattr(te, field)), err_msg=field
            )
        trunc = np.asarray(tl.truncated) & ~np.asarray(tl.terminated)
        n_trunc += trunc.sum()
        np.testing.assert_allclose(
            np.asarray(tl.final_value)[trunc], np.asarray(te.final_value)[trunc], rtol=1e-6
        )
        carry = next_l
    assert n_trunc > 0
    # An env truncated more than once per rollout needs the eager path.
    c8 = small_ppo_config(env_id="drift", n_envs=2, rollout_steps=16, minibatch_size=8)
    assert not make_train(c8, env, env.default_params).ppo.lazy_final_obs()
