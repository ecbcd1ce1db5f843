"""Each row of the expert's dataset records its river: evaluation episodes and rollout steps
against the env states they came from, on a toy env whose observation shows its river and
(slow) on a bank of 3 rivers (River-procgen-v0), its scripted demonstrations, and a whole
program whose balanced and unbalanced lanes share it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from gymnax.environments import environment, spaces

import synjax
from synjax.agents.config import TrainConfig
from synjax.agents.evaluation import evaluate_pool
from synjax.agents.lanes import LaneValues
from synjax.agents.networks import ActionSpec
from synjax.agents.ppo import PPO
from synjax.agents.synergy import demo_rivers
from synjax.agents.trainer import make_train
from synjax.data.river_demonstrator import generate_river_demonstrations
from synjax.envs.state_obs import StateObsEnv

N_RIVERS = 3


@struct.dataclass
class ToyState(environment.EnvState):
    river: jax.Array = 0


@struct.dataclass
class ToyParams(environment.EnvParams):
    max_steps_in_episode: int = 9


class ToyBank(StateObsEnv):
    """Episodes on one of 3 rivers (drawn at reset), observed as (river, time); an episode on
    river r ends after r + 2 steps (or 9)."""

    @property
    def default_params(self) -> ToyParams:
        return ToyParams()

    def transition(self, key, state, action, params):
        state = state.replace(time=state.time + 1)
        return state, jnp.float32(1.0), state.time >= state.river + 2, {}

    def reset_state(self, key, params=None):
        return ToyState(time=0, river=jax.random.randint(key, (), 0, N_RIVERS))

    def get_obs(self, state, params=None, key=None):
        return jnp.stack([state.river, state.time]).astype(jnp.float32)

    def action_space(self, params=None):
        return spaces.Discrete(2)

    def observation_space(self, params):
        return spaces.Box(0.0, 9.0, (2,), jnp.float32)


def played(env, params, keys, *, n_episodes, max_steps, n_slots, record):
    """`evaluate_pool` of `len(keys)` uniformly random policies, the first `record` recorded."""
    spec = ActionSpec.of(env.action_space(params))
    uniform = lambda p, obs: jnp.broadcast_to(p, (obs.shape[0], spec.n_logits))  # noqa: E731
    return jax.jit(
        lambda k: evaluate_pool(
            k,
            [(uniform, jnp.zeros((len(keys), spec.n_logits)))],
            env,
            params,
            n_episodes=n_episodes,
            max_steps=max_steps,
            action_spec=spec,
            greedy=False,
            n_slots=n_slots,
            record=record,
        )
    )(keys)


def test_evaluations_record_each_episodes_river():
    env, params = ToyBank(), ToyParams()
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    # fewer slots than episodes: slots restart onto other policies' episodes
    res = played(env, params, keys, n_episodes=8, max_steps=6, n_slots=5, record=2)
    assert res.river.shape == (2, 8) and res.river.dtype == jnp.int32  # the recorded policies'
    seen = np.broadcast_to(np.asarray(res.river)[:, :, None], res.obs.shape[:3])
    valid = np.asarray(res.valid[:2])
    np.testing.assert_array_equal(seen[valid], np.asarray(res.obs)[..., 0][valid])
    assert len(set(np.asarray(res.river).ravel())) == N_RIVERS


def test_rollout_steps_record_their_episodes_river():
    env, params = ToyBank(), ToyParams()
    c = TrainConfig(n_envs=4, rollout_steps=4 * 12, hidden=(8,))
    ppo = PPO(c, env, params)
    init = lambda k: ppo.init(k, jax.random.fold_in(k, 1), c.hyperparams())  # noqa: E731
    _, traj = jax.jit(lambda k: ppo.rollout(init(k), jax.random.fold_in(k, 2)))(
        jax.random.PRNGKey(0)
    )
    assert traj.river.shape == (12, 4)
    np.testing.assert_array_equal(np.asarray(traj.river), np.asarray(traj.obs[..., 0]))
    assert len(set(np.asarray(traj.river).ravel())) == N_RIVERS


@pytest.fixture(scope="module")
def bank_kwargs(tmp_path_factory):
    cache = tmp_path_factory.mktemp("river_rows")
    return dict(n_rivers=N_RIVERS, obs_mode="state", world_res=1.0, cache_dir=str(cache))


@pytest.fixture(scope="module")
def bank(bank_kwargs):
    return synjax.make("River-procgen-v0", **bank_kwargs)


@pytest.mark.slow  # compiles the bank's evaluation (~25 s); toy twin above
def test_bank_evaluation_episodes_record_the_river_they_start_on(bank):
    env, params = bank
    n_ep, keys = 8, jax.random.split(jax.random.PRNGKey(1), 2)
    res = played(env, params, keys, n_episodes=n_ep, max_steps=12, n_slots=6, record=2)
    assert res.river.shape == (2, n_ep) and res.river.dtype == jnp.int32
    for p in range(2):  # each episode's start state, from its own reset key
        k_reset = jax.random.split(jax.random.split(keys[p])[0], n_ep)
        start = jax.vmap(lambda k: env.reset_state(k, params))(k_reset)
        np.testing.assert_array_equal(np.asarray(res.river[p]), np.asarray(start.river))
        first = jax.vmap(lambda s: env.get_obs(s, params))(start)
        np.testing.assert_allclose(np.asarray(res.obs[p, :, 0]), np.asarray(first), atol=1e-6)
    assert len(set(np.asarray(res.river).ravel())) > 1


@pytest.mark.slow  # compiles the bank's rollout (~10 s); toy twin above
def test_bank_rollout_steps_record_their_episodes_river(bank, bank_kwargs):
    env, params = bank
    kwargs = tuple(f"{k}={v}" for k, v in bank_kwargs.items())
    c = TrainConfig(env_id="River-procgen-v0", env_kwargs=kwargs, n_envs=4, rollout_steps=4 * 30)
    ppo = PPO(c, env, params)
    state = ppo.init(jax.random.PRNGKey(0), jax.random.PRNGKey(1), c.hyperparams())
    after, traj = jax.jit(ppo.rollout)(state, jax.random.PRNGKey(2))
    river, done = np.asarray(traj.river), np.asarray(traj.terminated | traj.truncated)
    assert river.shape == (30, 4)
    np.testing.assert_array_equal(river[0], np.asarray(state.env_state.river))
    changed = river[1:] != river[:-1]
    assert not (changed & ~done[:-1]).any()  # a river changes only where an episode ended
    np.testing.assert_array_equal(
        river[-1][~done[-1]], np.asarray(after.env_state.river)[~done[-1]]
    )


@pytest.mark.slow  # compiles the pilot on the bank (~12 s)
def test_scripted_bank_demonstrations_carry_their_rivers(bank):
    env, params = bank
    demos = generate_river_demonstrations(jax.random.PRNGKey(3), env, params, n_traj=6, traj_len=4)
    river = demo_rivers(demos)
    assert set(demos.states) == {"river"} and river.shape == (demos.n_steps,)
    for e in range(6):  # constant in each episode, that of the pilot's start state
        rows = demos.episode == e
        assert len(set(river[rows])) == 1
    assert not demos.records_states()  # a label, not states to render observations from


@pytest.mark.slow  # compiles a whole PPO+DynamicBC program on the bank (~60 s)
def test_a_program_grows_and_balances_rows_of_every_river(bank_kwargs):
    kwargs = tuple(f"{k}={v}" for k, v in bank_kwargs.items())
    common = dict(
        env_id="River-procgen-v0",
        env_kwargs=kwargs,
        method="ppo_dynamic_bc",
        total_steps=4 * 256,
        n_envs=8,
        rollout_steps=256,
        minibatch_size=128,
        update_epochs=1,
        n_seeds=1,
        eval_interval=512,
        n_eval_episodes=4,
        eval_max_steps=60,
        n_demo_episodes=4,
        bc_init_epochs=1,
        bc_retrain_epochs=2,
        bc_retrain_latest=300,
        dataset_capacity=2000,
        t_reward=-100.0,
        dataset_selection="both",
        adv_top_fraction=0.1,
        dedup=False,
        progress=False,
    )
    configs = [TrainConfig(**common), TrainConfig(**common, bc_river_balance=True)]
    lanes = LaneValues.of(configs)
    assert lanes.river_balances == {False, True}
    trainer = make_train(configs[0], *configs[0].make_env(), lanes)
    key = jax.random.PRNGKey(0)
    hp = jax.tree.map(lambda *x: jnp.stack(x), *[c.hyperparams() for c in configs])
    carry, m = jax.jit(trainer.train)(jnp.stack([key, key]), hp)
    ds = carry.synergy.dataset
    demo = np.asarray(trainer.expert.demo_river)
    for lane in range(2):
        valid, is_demo = np.asarray(ds.valid[lane]), np.asarray(ds.is_demo[lane])
        river = np.asarray(ds.river[lane])
        np.testing.assert_array_equal(river[: len(demo)], demo)
        added = river[valid & ~is_demo]
        assert added.size > 0 and set(added) == set(range(N_RIVERS))
    # Both lanes retrain at each evaluation, and their experts differ.
    assert (np.asarray(m["expert_retrained"])[1] == 1).all()
    p0, p1 = (jax.tree.map(lambda x, i=i: x[i], carry.synergy.expert_params) for i in (0, 1))
    assert any(
        not np.allclose(a, b) for a, b in zip(jax.tree.leaves(p0), jax.tree.leaves(p1), strict=True)
    )
