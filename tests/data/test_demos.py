"""The demonstration format and loader (synjax.data.demos)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from synjax.data import (
    DemoFormatError,
    Demonstrations,
    human_demonstrations_path,
    load_demonstrations,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_HUMAN_DEMOS = REPO_ROOT.parent / "shared/data/cliff_human_demos.npz"
HUMAN_DEMOS = human_demonstrations_path("CliffCircular-v0")


def _valid_arrays(n_episodes: int = 3, length: int = 4, obs_dim: int = 25) -> dict:
    t = n_episodes * length
    rng = np.random.default_rng(0)
    done = np.zeros(t, np.int8)
    done[length - 1 :: length] = 1
    return {
        "obs": rng.integers(0, 2, (t, obs_dim)).astype(np.int8),
        "act": rng.integers(0, 5, t).astype(np.int64),
        "rew": rng.integers(0, 3, t).astype(np.float32),
        "done": done,
        "episode": np.repeat(np.arange(n_episodes, dtype=np.int32), length),
    }


def _write(tmp_path: Path, name: str, arrays: dict) -> Path:
    path = tmp_path / name
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def test_human_file_loads():
    """The shipped file is the paper's: 100 episodes, 3017 rows, returns as the data README."""
    demos = load_demonstrations(HUMAN_DEMOS, obs_dim=25, action_dims=(5,))
    assert demos.n_steps == 3017
    assert demos.n_episodes == 100
    returns = demos.episode_returns()
    assert returns.shape == (100,)
    assert abs(returns.mean() - 19.54) < 0.01
    assert int((returns == 20).sum()) == 92
    assert demos.obs.dtype == np.float32 and demos.obs.shape == (3017, 25)
    assert demos.act.dtype == np.int32 and demos.act.shape == (3017,)
    assert demos.done.dtype == bool and demos.done[-1]
    assert demos.episode_lengths().sum() == 3017
    assert demos.episode_lengths().max() <= 128


@pytest.mark.skipif(not SHARED_HUMAN_DEMOS.exists(), reason="shared human demonstrations absent")
def test_shipped_human_file_is_the_shared_one():
    assert HUMAN_DEMOS.read_bytes() == SHARED_HUMAN_DEMOS.read_bytes()


def test_human_demonstrations_exist_only_where_shipped():
    assert HUMAN_DEMOS.is_file() and HUMAN_DEMOS.parent.name == "files"
    with pytest.raises(ValueError, match="no human demonstrations are shipped for 'River-v0'"):
        human_demonstrations_path("River-v0")


def test_valid_file_and_round_trip(tmp_path):
    arrays = _valid_arrays()
    path = _write(tmp_path, "ok.npz", arrays)
    demos = load_demonstrations(path, obs_dim=25, action_dims=(5,))
    assert demos.n_steps == 12 and demos.n_episodes == 3 and demos.obs_dim == 25
    np.testing.assert_array_equal(demos.obs, arrays["obs"].astype(np.float32))
    np.testing.assert_array_equal(demos.act, arrays["act"])
    np.testing.assert_allclose(
        demos.episode_returns(), arrays["rew"].reshape(3, 4).sum(1).astype(np.float64)
    )
    out = demos.save(tmp_path / "copy.npz")
    assert out == tmp_path / "copy.npz" and out.exists()
    again = load_demonstrations(out, obs_dim=25, action_dims=(5,))
    for k in ("obs", "act", "rew", "done", "episode"):
        np.testing.assert_array_equal(getattr(again, k), getattr(demos, k))
    # float observations survive too, and the save path is used exactly (no ".npz" added)
    float_demos = Demonstrations(
        obs=demos.obs + 0.5, act=demos.act, rew=demos.rew, done=demos.done, episode=demos.episode
    )
    out = float_demos.save(tmp_path / "floats.data")
    assert out.name == "floats.data"
    np.testing.assert_array_equal(load_demonstrations(out).obs, float_demos.obs)


def test_demonstrations_are_frozen_and_read_only():
    demos = Demonstrations(**_valid_arrays())
    with pytest.raises(AttributeError):
        demos.obs = np.zeros((12, 25))  # type: ignore[misc]
    with pytest.raises(ValueError):
        demos.obs[0, 0] = 3.0


def test_multi_discrete_actions(tmp_path):
    arrays = _valid_arrays()
    arrays["act"] = np.stack([arrays["act"] % 3, arrays["act"] % 2], axis=1)
    demos = load_demonstrations(_write(tmp_path, "md.npz", arrays), action_dims=(3, 2))
    assert demos.act.shape == (12, 2)
    arrays["act"][5, 1] = 2
    with pytest.raises(DemoFormatError, match=r"md2\.npz: 'act' has value 2 at row 5, branch 1"):
        load_demonstrations(_write(tmp_path, "md2.npz", arrays), action_dims=(3, 2))
    with pytest.raises(DemoFormatError, match=r"2 branch"):
        load_demonstrations(_write(tmp_path, "md3.npz", arrays), action_dims=(5,))


def _corrupt(name: str) -> dict:
    a = _valid_arrays()
    if name == "obs_1d":
        a["obs"] = a["obs"][:, 0]
    elif name == "rew_short":
        a["rew"] = a["rew"][:-1]
    elif name == "act_range":
        a["act"][7] = 7
    elif name == "act_float":
        a["act"] = a["act"].astype(np.float32)
    elif name == "obs_text":
        a["obs"] = np.array([["x"] * 25] * 12)
    elif name == "missing_key":
        del a["rew"]
    elif name == "episode_decreasing":
        a["episode"][5] = 0
    elif name == "done_mid_episode":
        a["done"][1] = 1
    elif name == "boundary_without_done":
        a["done"][3] = 0
    elif name == "missing_final_done":
        a["done"][-1] = 0
    elif name == "done_value":
        a["done"][2] = 2
    elif name == "rew_nan":
        a["rew"] = a["rew"].copy()
        a["rew"][4] = np.nan
    elif name == "empty":
        a = {k: v[:0] for k, v in a.items()}
    return a


@pytest.mark.parametrize(
    ("case", "pattern"),
    [
        ("obs_1d", r"'obs' must be 2-D"),
        ("rew_short", r"'rew' has shape \(11,\), expected \(12,\)"),
        ("act_range", r"'act' has value 7 at row 7, expected 0\.\.4"),
        ("act_float", r"'act' must be an integer array"),
        ("obs_text", r"'obs' must be numeric"),
        ("missing_key", r"missing key 'rew'"),
        ("episode_decreasing", r"'episode' decreases at row 5"),
        ("done_mid_episode", r"'done' is 1 at row 1 but episode 0 continues"),
        ("boundary_without_done", r"episode 0 ends at row 3 without done=1"),
        ("missing_final_done", r"episode 2 ends at the file's final row without done=1"),
        ("done_value", r"'done' has value 2 at row 2"),
        ("rew_nan", r"'rew' has a non-finite value at row 4"),
        ("empty", r"no rows"),
    ],
)
def test_corrupted_files_raise_naming_file_and_problem(tmp_path, case, pattern):
    path = _write(tmp_path, f"bad_{case}.npz", _corrupt(case))
    with pytest.raises(DemoFormatError, match=pattern) as info:
        load_demonstrations(path, obs_dim=25, action_dims=(5,))
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(str(path) + ": ")


def test_obs_dim_mismatch(tmp_path):
    path = _write(tmp_path, "dim.npz", _valid_arrays(obs_dim=9))
    with pytest.raises(ValueError, match=r"dim\.npz: 'obs' has shape \(12, 9\), expected obs_dim"):
        load_demonstrations(path, obs_dim=25)
    assert load_demonstrations(path).obs_dim == 9  # fine without the check


def test_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.npz: no such file"):
        load_demonstrations(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip archive")
    with pytest.raises(
        ValueError, match=r"junk\.npz: not an \.npz archive .*: it starts with b'this is "
    ) as e:
        load_demonstrations(junk)
    assert "pickle" not in str(e.value)  # a text file renamed .npz is not offered unsafe loading
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(
        ValueError, match=r"single\.npy: not an \.npz archive .*a single \.npy array"
    ):
        load_demonstrations(single)


def test_constructor_validates():
    a = _valid_arrays()
    a["done"][-1] = 0
    with pytest.raises(DemoFormatError, match=r"<Demonstrations>: episode 2 ends"):
        Demonstrations(**a)


def _cliff_states(n: int) -> tuple[dict, np.ndarray]:
    """`n` CliffCircular reset states as a field -> (n, ...) dict, and their observations."""
    import jax

    import synjax

    env, params = synjax.make("CliffCircular-v0")
    reset = jax.jit(jax.vmap(lambda k: env.reset_env(k, params)))  # one compile, not one per op
    obs, states = reset(jax.random.split(jax.random.key(0), n))
    fields = {k: np.asarray(getattr(states, k)) for k in ("pos", "extra", "visited", "time")}
    return fields, np.asarray(obs)


def test_recorded_states_round_trip_and_old_files_have_none(tmp_path):
    """Files may carry the env state before each action (`state_<field>` and `env`, as the
    teleop writes them); they load with `load_demonstrations` as before, and files without
    them load as before too (`states` None)."""
    a = _valid_arrays()
    rng = np.random.default_rng(1)
    states = {
        "pos": rng.integers(2, 10, (12, 2)).astype(np.int32),
        "visited": rng.random((12, 20)) < 0.5,
        "yaw": rng.random(12).astype(np.float32),
    }
    demos = Demonstrations(**a, states=states, env_name="CliffCircular-v0")
    path = demos.save(tmp_path / "with_states.npz")
    assert not list(tmp_path.glob(".*.tmp"))  # written through a temporary file, renamed
    back = load_demonstrations(path, obs_dim=25, action_dims=(5,))
    assert back.env_name == "CliffCircular-v0" and set(back.states) == set(states)
    for k, v in states.items():
        np.testing.assert_array_equal(back.states[k], v)
        assert back.states[k].dtype == v.dtype
    old = load_demonstrations(_write(tmp_path, "old.npz", a), obs_dim=25, action_dims=(5,))
    assert old.states is None and old.env_name is None
    bad = {**a, "state_pos": np.zeros((3, 2))}
    with pytest.raises(
        DemoFormatError, match=r"'state_pos' has shape \(3, 2\), expected \(12, \.\.\.\)"
    ):
        load_demonstrations(_write(tmp_path, "bad_state.npz", bad))
    bad = {**a, "state_pos": states["pos"], "env": np.zeros(2)}
    with pytest.raises(DemoFormatError, match=r"'env' must be a single string"):
        load_demonstrations(_write(tmp_path, "bad_env.npz", bad))


def test_observations_rendered_from_states_and_the_trainer_uses_them(tmp_path):
    import synjax
    from synjax.agents.config import TrainConfig
    from synjax.agents.synergy import load_demos_for
    from synjax.data.demos import render_observations

    a = _valid_arrays()
    states, obs = _cliff_states(len(a["obs"]))
    env, params = synjax.make("CliffCircular-v0")
    demos = Demonstrations(**{**a, "obs": np.zeros((12, 3))}, states=states, env_name=env.name)
    np.testing.assert_array_equal(render_observations(demos, env, params, chunk=5), obs)
    # The trainer observes a file with states in its own mode, whatever `obs` holds.
    path = demos.save(tmp_path / "d.npz")
    _, run_obs, _ = load_demos_for(
        TrainConfig(env_id="CliffCircular-v0", demos=str(path)), env, params
    )
    np.testing.assert_array_equal(run_obs, obs)
    # A file without states must hold the run's observations, as before.
    plain = _write(tmp_path, "plain.npz", _valid_arrays(obs_dim=9))
    with pytest.raises(
        DemoFormatError, match=r"plain\.npz: 'obs' has shape \(12, 9\), expected obs_dim 25"
    ):
        load_demos_for(TrainConfig(env_id="CliffCircular-v0", demos=str(plain)), env, params)
    for changed, pattern in (
        ({"env_name": "River[default]"}, r"recorded on 'River\[default\]', not on this run's env"),
        (
            {"states": {k: v for k, v in states.items() if k != "visited"}},
            r"field\(s\) \['visited'\] missing",
        ),
        (
            {"states": {**states, "visited": states["visited"][:, :5]}},
            r"state_visited has shape \(5,\) per row, this env's state has \(20,\)",
        ),
        ({"states": None}, "no recorded states"),
    ):
        other = Demonstrations(**{**a, "states": states, "env_name": env.name, **changed})
        with pytest.raises(DemoFormatError, match=pattern):
            render_observations(other, env, params)


def test_actions_with_a_trailing_axis_of_one_are_one_branch(tmp_path):
    """`act` (T, 1) is one branch, as (T,): the trainer gives it the env's action shape, (T,)
    for CliffCircular's Discrete(5) (a (T, 1) dataset used to fail in the first update with a
    concatenate TypeError), and a (T,) file serves a one-branch MultiDiscrete env as (T, 1)."""
    import synjax
    from synjax.agents.bc import demo_act
    from synjax.agents.config import TrainConfig
    from synjax.agents.networks import ActionSpec
    from synjax.agents.trainer import make_train

    a = _valid_arrays()
    path = _write(tmp_path, "act_column.npz", {**a, "act": a["act"][:, None]})
    assert load_demonstrations(path, action_dims=(5,)).act.shape == (12, 1)
    env, params = synjax.make("CliffCircular-v0")
    config = TrainConfig(env_id="CliffCircular-v0", demos=str(path), dataset_capacity=100)
    expert = make_train(config, env, params).expert
    np.testing.assert_array_equal(expert.demo_act, a["act"])  # (12,), the env's shape
    assert demo_act(a["act"], ActionSpec((5,), True)).shape == (12, 1)
    with pytest.raises(
        ValueError, match=r"actions have shape \(12, 2\), expected \(12,\) \(1 branch"
    ):
        demo_act(np.zeros((12, 2)), ActionSpec((5,), False))


def test_bool_observations_and_episode_gaps_are_accepted(tmp_path):
    """Bool observations are 0/1 (exact in float32); episode indices only separate episodes,
    so a file that dropped some (0, 2, 5) loads as it is, its episodes counted from `done`."""
    a = _valid_arrays()
    as_bool = load_demonstrations(_write(tmp_path, "bool.npz", {**a, "obs": a["obs"].astype(bool)}))
    np.testing.assert_array_equal(as_bool.obs, a["obs"].astype(np.float32))
    gaps = load_demonstrations(
        _write(tmp_path, "gaps.npz", {**a, "episode": np.repeat([0, 2, 5], 4)})
    )
    np.testing.assert_array_equal(gaps.episode, np.repeat([0, 2, 5], 4))
    np.testing.assert_array_equal(gaps.episode_ids(), np.repeat([0, 1, 2], 4))
    assert gaps.n_episodes == 3 and gaps.episode_lengths().tolist() == [4, 4, 4]


def test_values_beyond_float32_and_outside_the_envs_space_are_refused(tmp_path):
    """Finite float64 values beyond float32's range would become inf: refused by the loader.
    Observations the env never makes (1e30 in CliffCircular's 0/1 windows, which saturate the
    expert's tanh layers) are refused by the trainer, naming the row, the column and the space."""
    import synjax
    from synjax.agents.config import TrainConfig
    from synjax.agents.synergy import load_demos_for

    a = _valid_arrays()
    obs = a["obs"].astype(np.float64)
    obs[4, 7] = -1e300
    with pytest.raises(
        DemoFormatError, match=r"'obs' has value -1e\+300 at row 4, beyond the range of float32"
    ):
        load_demonstrations(_write(tmp_path, "f64.npz", {**a, "obs": obs}))
    rew = a["rew"].astype(np.float64)
    rew[9] = 1e39
    with pytest.raises(DemoFormatError, match=r"'rew' has value 1e\+39 at row 9, beyond the range"):
        load_demonstrations(_write(tmp_path, "rew64.npz", {**a, "rew": rew}))
    obs = a["obs"].astype(np.float32)
    obs[6, 3] = 1e30
    path = _write(tmp_path, "huge.npz", {**a, "obs": obs})
    assert load_demonstrations(path).obs[6, 3] == np.float32(1e30)  # the format allows it
    env, params = synjax.make("CliffCircular-v0")
    with pytest.raises(
        DemoFormatError,
        match=r"huge\.npz: 'obs' has value 1e\+30 at row 6, column 3, "
        r"outside the env's observation space \[0, 1\] there: the env never observes it",
    ):
        load_demos_for(TrainConfig(env_id="CliffCircular-v0", demos=str(path)), env, params)
