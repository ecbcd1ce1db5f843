"""An env added in one place: a toy env registered with `synjax.register` trains with its own
scripted demonstrations, renders through the Gymnasium adapter, says what its returns mean, and
gets the teleop's clear refusal; every env id has one row."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from gymnax.environments import environment, spaces

import synjax
from synjax.data import Demonstrations
from synjax.registry import SYNJAX_ENVS, EnvRow, env_row, resolve

TOY = "Toy-v0"


@struct.dataclass
class ToyState(environment.EnvState):
    pos: jax.Array
    time: int


class Toy(environment.Environment):
    """A walk on a line of 7 cells: step right (1) or left (0); +1 a step right, the end at
    either edge or after 10 steps."""

    @property
    def default_params(self):
        return environment.EnvParams(max_steps_in_episode=10)

    def action_space(self, params=None):
        return spaces.Discrete(2)

    def observation_space(self, params):
        return spaces.Box(0.0, 1.0, (7,), jnp.float32)

    def step_env(self, key, state, action, params):
        pos = state.pos + 2 * action - 1
        state = ToyState(pos=pos, time=state.time + 1)
        done = (pos <= 0) | (pos >= 6) | (state.time >= params.max_steps_in_episode)
        return self.get_obs(state), state, action.astype(jnp.float32), done, {}

    def reset_env(self, key, params):
        state = ToyState(pos=jnp.int32(3), time=0)
        return self.get_obs(state), state

    def get_obs(self, state, params=None, key=None):
        return jax.nn.one_hot(state.pos, 7)


def toy_demonstrations(key, env, env_params, n_episodes):
    """Always right: 3 steps an episode."""
    obs = np.tile(np.eye(7, dtype=np.float32)[3:6], (n_episodes, 1))
    n = len(obs)
    return Demonstrations(
        obs=obs,
        act=np.ones(n, np.int32),
        rew=np.ones(n, np.float32),
        done=np.tile([0, 0, 1], n_episodes).astype(bool),
        episode=np.repeat(np.arange(n_episodes), 3),
    )


def toy_frame(env, params):
    return lambda state: (
        np.full((4, 7, 3), 255, np.uint8)
        * (np.arange(7) == int(state.pos))[None, :, None].astype(np.uint8)
    )


@pytest.fixture(scope="module", autouse=True)
def toy():
    synjax.register(
        TOY,
        lambda **kw: (Toy(), Toy().default_params),
        demonstrator=toy_demonstrations,
        full_return=3.0,
        return_scale="3 is the most an episode returns",
        frame=toy_frame,
    )
    yield
    from synjax import registry

    del registry._USER_ENVS[TOY]


def test_every_synjax_id_has_one_row_naming_functions_that_exist():
    for env_id, row in SYNJAX_ENVS.items():
        assert isinstance(row, EnvRow) and env_row(env_id) is row
        refs = [row.build, row.demonstrator, row.frame, row.frame_is_obs]
        if row.reset_option is not None:
            refs += [row.reset_option.count, row.reset_option.start]
        for ref in refs:
            if ref is not None:
                assert callable(resolve(ref)), (env_id, ref)
    with pytest.raises(ValueError, match="already registered"):
        synjax.register("River-v0", lambda: None)
    with pytest.raises(
        ValueError, match=r"register\('Mine-v0'\): .*unexpected keyword.*fields are those of EnvRow"
    ):
        synjax.register("Mine-v0", lambda: None, demonstartor=toy_demonstrations)


def test_a_registered_env_trains_with_its_own_demonstrations(tmp_path):
    from synjax.agents import TrainConfig
    from synjax.runner import run, run_report

    config = TrainConfig(
        env_id=TOY,
        method="ppo_static_bc",
        n_seeds=1,
        n_envs=4,
        rollout_steps=32,
        minibatch_size=16,
        update_epochs=1,
        total_steps=32,
        eval_interval=32,
        n_eval_episodes=2,
        n_demo_episodes=5,
        bc_init_epochs=20,
        progress=False,
    )
    result = run(config, write=False)
    assert result.metrics["expert_accuracy"][0, 0] == 1.0  # always right, as demonstrated
    assert np.isfinite(result.metrics["policy_loss"]).all()
    assert "(3 is the most an episode returns)" in run_report(result)


def test_a_registered_env_renders_through_gymnasium():
    from synjax.gymnasium import make

    env = make(TOY, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (4, 7, 3) and frame[:, 3].min() == 255 and frame[:, 2].max() == 0
    env.step(1)
    assert env.render()[:, 4].min() == 255
    env.close()


def test_the_teleop_refuses_a_registered_env_without_a_page():
    from synjax.teleop import TeleopError
    from synjax.teleop.session import make_teleop_env

    with pytest.raises(
        TeleopError,
        match=rf"--env {TOY}: the teleop has no page for it; it knows CliffCircular-v0, ",
    ):
        make_teleop_env(TOY)
