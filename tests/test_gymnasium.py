"""The Gymnasium adapter (`synjax.gymnasium`): check_env, batches, NEXT_STEP and SAME_STEP
auto-reset, seeding, host-array packing, specs, errors."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from synjax import gymnasium as sg  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RIVER_RGB = dict(obs_mode="rgb", img_size=16)  # a small camera keeps the renders quick
# One CliffCircular batch for every vector test (the same env and shapes: compiled once), with
# a short time limit for truncations.
CLIFF = dict(num_envs=8, max_steps_in_episode=4)
SAME, NEXT = gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    # rgb is slow (CI time): the camera's compile; river-state checks the same adapter.
    [
        ("CliffCircular-v0", {}),
        ("River-v0", dict(obs_mode="state")),
        pytest.param("River-v0", RIVER_RGB, marks=pytest.mark.slow),
    ],
    ids=["cliff", "river-state", "river-rgb"],
)
def test_check_env(env_id, kwargs):
    env = sg.make(env_id, **kwargs)
    check_env(env)  # with its render mode (from env.spec) and close checks; warnings are errors
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space


def test_make_vec_batches():
    venv = sg.make_vec("CliffCircular-v0", **CLIFF)
    assert venv.metadata["autoreset_mode"] is NEXT  # Gymnasium's default
    assert venv.spec.max_episode_steps == 4 and venv.spec.kwargs["autoreset_mode"] is NEXT
    assert venv.single_observation_space == gym.spaces.Box(0.0, 1.0, (25,), np.float32)
    assert venv.single_action_space == gym.spaces.Discrete(5)
    assert venv.observation_space.shape == (8, 25) and venv.action_space.shape == (8,)
    obs, info = venv.reset(seed=0)
    assert obs.dtype == np.float32 and obs in venv.observation_space and info == {}
    obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
    assert obs.shape == (8, 25) and obs.dtype == np.float32 and obs in venv.observation_space
    assert rew.shape == term.shape == trunc.shape == (8,)
    assert rew.dtype == np.float32 and term.dtype == trunc.dtype == np.bool_
    assert info["discount"].shape == (8,) and info["_discount"].dtype == np.bool_
    frames = sg.make_vec("CliffCircular-v0", render_mode="rgb_array", autoreset_mode=SAME, **CLIFF)
    frames.reset(seed=0)
    assert [f.shape for f in frames.render()] == [(192, 192, 3)] * 8


def _run_until_both(venv, actions_at, steps):
    """Step with `actions_at(t)`; check each step's auto-reset against the env's own `step_env`
    from the states before it, and every observation against the space; return where
    terminated and truncated were seen."""
    env, params = venv.env, venv.env_params
    keys = jax.random.split(jax.random.key(0), venv.num_envs)  # the rules use no key
    step_env = jax.jit(jax.vmap(lambda s, a: env.step_env(keys[0], s, a, params)[0]))
    observe = jax.jit(jax.vmap(lambda s: env.get_obs(s, params)))
    venv.reset(seed=1)
    seen_term, seen_trunc = np.zeros(venv.num_envs, bool), np.zeros(venv.num_envs, bool)
    for t in range(steps):
        before, actions = venv.states, actions_at(t)
        obs, _, term, trunc, info = venv.step(actions)
        assert obs in venv.observation_space
        done = term | trunc
        seen_term |= term
        seen_trunc |= trunc
        if not done.any():
            assert "final_obs" not in info
            continue
        expected = np.asarray(step_env(before, actions))
        np.testing.assert_array_equal(info["_final_obs"], done)
        np.testing.assert_array_equal(info["_final_info"], done)
        np.testing.assert_array_equal(info["_discount"], ~done)  # the top level: new episodes
        for i in np.flatnonzero(done):
            np.testing.assert_array_equal(info["final_obs"][i], expected[i])
            assert info["final_obs"][i] in venv.single_observation_space
            assert info["final_info"]["discount"][i] == (0.0 if term[i] else 1.0)
        assert all(info["final_obs"][i] is None for i in np.flatnonzero(~done))
        time = np.asarray(venv.states.time)
        assert (time[done] == 0).all() and (time[~done] > 0).all()  # fresh episodes
        np.testing.assert_array_equal(obs, np.asarray(observe(venv.states)))
    return seen_term, seen_trunc


def test_same_step_autoreset_cliff():
    # "up" walks into the border or an extra cliff (terminated); the no-op only hits the limit.
    venv = sg.make_vec("CliffCircular-v0", autoreset_mode="SameStep", **CLIFF)
    assert venv.metadata["autoreset_mode"] is SAME
    term, trunc = _run_until_both(venv, lambda t: np.ones(8, int), steps=12)
    assert term.any()
    term, trunc = _run_until_both(venv, lambda t: np.zeros(8, int), steps=9)
    assert trunc.all() and not term.any()


@pytest.mark.slow  # CI time: test_same_step_autoreset_cliff checks the same auto-reset
def test_same_step_autoreset_river():
    # Random moves, mostly climbing: out of the 1-15 m band or the banks (terminated, its last
    # observation past them, within the space's bounds), or the 6-step limit first.
    venv = sg.make_vec(
        "River-v0", num_envs=6, obs_mode="state", max_steps_in_episode=6, autoreset_mode=SAME
    )
    assert venv.single_action_space == gym.spaces.MultiDiscrete([3, 3, 3, 3])
    assert venv.action_space.shape == (6, 4)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, (20, 6, 4))
    actions[:, :3, 0] = 0  # the first three envs climb
    term, trunc = _run_until_both(venv, lambda t: actions[t], steps=20)
    assert term.any() and trunc.any()


def test_next_step_autoreset_cliff():
    # NEXT_STEP (the default): an ended episode's step returns its own last observation; the
    # env's next step ignores its action and resets it (reward 0, flags False, info masked).
    venv = sg.make_vec("CliffCircular-v0", **CLIFF)
    env, params = venv.env, venv.env_params
    key = jax.random.key(0)  # the rules use no key
    step_env = jax.jit(jax.vmap(lambda s, a: env.step_env(key, s, a, params)))
    observe = jax.jit(jax.vmap(lambda s: env.get_obs(s, params)))
    venv.reset(seed=1)
    rng = np.random.default_rng(0)
    pending, resets = np.zeros(8, bool), 0
    for _ in range(16):
        before, actions = venv.states, rng.integers(0, 5, 8)
        obs, rew, term, trunc, info = venv.step(actions)
        assert obs in venv.observation_space and "final_obs" not in info
        exp_obs, exp_state, exp_rew, exp_term, _ = step_env(before, actions)
        kept = ~pending
        np.testing.assert_array_equal(obs[kept], np.asarray(exp_obs)[kept])
        np.testing.assert_array_equal(rew[kept], np.asarray(exp_rew)[kept])
        np.testing.assert_array_equal(term[kept], np.asarray(exp_term)[kept])
        np.testing.assert_array_equal(trunc[kept], np.asarray(exp_state.time >= 4)[kept])
        np.testing.assert_array_equal(info["_discount"], kept)
        assert (rew[pending] == 0).all() and not (term | trunc)[pending].any()
        assert (np.asarray(venv.states.time)[pending] == 0).all()  # fresh episodes
        np.testing.assert_array_equal(obs[pending], np.asarray(observe(venv.states))[pending])
        resets += pending.sum()
        pending = term | trunc
    assert resets >= 16  # every env ends within 4 steps: reset at least twice in 16


@pytest.mark.parametrize(
    "kwargs",
    [{}, dict(max_steps_in_episode=5, n_extra_cliffs=6)],
    ids=["default", "short-6-cliffs"],
)
def test_cliff_single_env_steps_as_step_env(kwargs):
    """The single CliffCircular env steps on the host in NumPy: every step is `step_env`'s
    (observation, reward, flags, info and next state, values and dtypes), from random play and
    from a state one cell short of a full lap."""
    from synjax.envs.cliff_circular import make_state

    env = sg.make("CliffCircular-v0", **kwargs)
    assert env._host is not None
    inner, params = env.env, env.env_params
    step_env = jax.jit(lambda s, a: inner.step_env(jax.random.key(0), s, a, params))
    truncated = jax.jit(lambda s: inner.is_truncated(s, params))

    def check(action):
        before = env.state
        obs, reward, terminated, trunc, info = env.step(action)
        e_obs, e_state, e_reward, e_terminated, e_info = step_env(before, action)
        assert obs.dtype == np.float32 and info["discount"].dtype == np.float32
        np.testing.assert_array_equal(obs, np.asarray(e_obs))
        expected = (float(e_reward), bool(e_terminated), bool(truncated(e_state)))
        assert (reward, terminated, trunc) == expected
        assert info["discount"] == float(e_info["discount"])
        for x, y in zip(jax.tree.leaves(env.state), jax.tree.leaves(e_state), strict=True):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        return terminated, trunc

    rng = np.random.default_rng(0)
    env.reset(seed=0)
    ends = set()
    for _ in range(400):  # mostly no-ops, so that some episodes reach the time limit
        terminated, trunc = check(int(rng.choice(5, p=[0.96, 0.01, 0.01, 0.01, 0.01])))
        if terminated or trunc:
            ends.add((terminated, trunc))
            env.reset()
    assert (True, False) in ends and (False, True) in ends
    env.reset(seed=1)
    n = params.n_extra_cliffs
    env._host_state = env._host.start(make_state((3, 4), visited=range(1, 20), n_extra_cliffs=n))
    assert check(4) == (True, False)  # left onto track cell 0: the lap is complete


def test_host_bytes_round_trip():
    """The codec that carries states and outputs as one byte array, for every dtype kind the
    envs use: host bytes -> traced leaves -> bytes give the same bytes and values back."""
    tree = {
        "bool": np.array([True, False, True]),
        "float32": np.array([1.5, -np.inf, 3e-38], np.float32),
        "int32": np.array(-7, np.int32),
        "int8": np.array([-3, 127], np.int8),
        "uint8": np.arange(5, dtype=np.uint8).reshape(5, 1),
    }
    codec = sg._Codec.of(tree)
    assert [offset % 4 for offset, _ in codec.spans] == [0] * 5  # aligned views
    buf = np.concatenate(codec.pack_host(tuple(jax.tree.leaves(tree))))
    assert buf.shape == (codec.nbytes,) == (32,)
    back = np.asarray(jax.jit(lambda b: codec.pack(codec.unpack(b)))(buf))
    np.testing.assert_array_equal(back, buf)
    for name, value in codec.unpack_host(back).items():
        assert value.dtype == tree[name].dtype and value.shape == tree[name].shape
        np.testing.assert_array_equal(value, tree[name])


def _trajectory(venv, seed, n_steps=12):
    rng = np.random.default_rng(0)
    out = [venv.reset(seed=seed)[0]]
    for _ in range(n_steps):
        out.extend(venv.step(rng.integers(0, 5, venv.num_envs))[:4])
    out.append(venv.reset()[0])  # without a seed: continues from the internal key
    return out


def test_seeding():
    for mode in (NEXT, SAME):
        a, b = (sg.make_vec("CliffCircular-v0", autoreset_mode=mode, **CLIFF) for _ in range(2))
        for x, y in zip(_trajectory(a, 7), _trajectory(b, 7), strict=True):
            np.testing.assert_array_equal(x, y)
        assert not np.array_equal(a.reset(seed=8)[0], b.reset(seed=7)[0])
    one = sg.make("CliffCircular-v0")
    first = [one.reset(seed=3)[0], one.step(2), one.reset()[0]]
    again = [one.reset(seed=np.int64(3))[0], one.step(np.int64(2)), one.reset()[0]]
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[2], again[2])
    assert first[1][1:] == again[1][1:]
    assert one.np_random_seed == 3  # Gymnasium took it too, as a Python int


def test_bad_input():
    with pytest.raises(ValueError, match="unknown env id 'Nope-v0'"):
        sg.make_vec("Nope-v0", num_envs=2)
    for n in (0, -1, 2.5):
        with pytest.raises(ValueError, match=re.escape(f"num_envs {n!r}: expected an int >= 1")):
            sg.make_vec("CliffCircular-v0", num_envs=n)
    with pytest.raises(ValueError, match="render_mode 'human'"):
        sg.make("CliffCircular-v0", render_mode="human")
    venv = sg.make_vec("CliffCircular-v0", **CLIFF)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros(8, int))
    with pytest.raises(
        ValueError, match=re.escape("seed -1: expected None or an int in [0, 2**32)")
    ):
        venv.reset(seed=-1)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape("shape (2,); expected shape (8,) (num_envs=8)")):
        venv.step(np.zeros(2, int))
    with pytest.raises(ValueError, match=re.escape("actions[1] = 5 is out of the action space")):
        venv.step(np.array([0, 5, 1, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="dtype float64"):
        venv.step(np.zeros(8))
    env = sg.make("CliffCircular-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape("action -1 is out of the action space")):
        env.step(-1)
    with pytest.raises(
        ValueError, match=re.escape("action [1, 2] has shape (2,); expected shape ()")
    ):
        env.step([1, 2])
    offered = (
        "expected AutoresetMode.NEXT_STEP ('NextStep') or AutoresetMode.SAME_STEP ('SameStep')"
    )
    for bad in (gym.vector.AutoresetMode.DISABLED, "bogus"):
        with pytest.raises(ValueError, match=re.escape(f"autoreset_mode {bad!r}: {offered}")):
            sg.make_vec("CliffCircular-v0", autoreset_mode=bad, **CLIFF)


def test_bad_reset_changes_nothing():
    # A bad seed or option is refused before the reset: the episode goes on as if not called.
    a, b = (sg.make("CliffCircular-v0") for _ in range(2))
    for env in (a, b):
        env.reset(seed=5)
        env.step(0)
    for seed in (np.float64(1.0), True, 2**32, [1, 2]):
        with pytest.raises(ValueError, match=re.escape(f"seed {seed!r}: expected None or an int")):
            a.reset(seed=seed)
    with pytest.raises(ValueError, match="reset options"):
        a.reset(seed=1, options={"x": 1})
    for x, y in zip(a.step(0), b.step(0), strict=True):
        np.testing.assert_array_equal(x, y)


def test_registered_with_gymnasium():
    env = gym.make("synjax/CliffCircular-v0", max_steps_in_episode=10)
    assert (
        isinstance(env.unwrapped, sg.SynjaxEnv)
        and env.unwrapped.env_params.max_steps_in_episode == 10
    )
    assert env.spec.max_episode_steps == 10  # the env's own limit, and no TimeLimit over it
    assert (
        gym.make("synjax/CliffCircular-v0", max_steps_in_episode=300).spec.max_episode_steps == 300
    )
    assert sg.make("River-v0", obs_mode="state").spec.max_episode_steps == 1000
    venv = gym.make_vec(
        "synjax/CliffCircular-v0", num_envs=2, vectorization_mode="vector_entry_point"
    )
    assert isinstance(venv, sg.SynjaxVectorEnv) and venv.num_envs == 2
    assert venv.spec.max_episode_steps == 128


def test_core_does_not_import_gymnasium():
    """Only synjax/gymnasium.py imports Gymnasium (gymnax, a dependency, does on its own)."""
    pattern = re.compile(r"^\s*(import|from)\s+gymnasium\b", re.M)
    users = [
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "synjax").rglob("*.py")
        if pattern.search(p.read_text())
    ]
    assert users == ["synjax/gymnasium.py"]
