"""TrainConfig: validation, traced hyperparameters, sweeps (one compile for a grid)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents.config import (
    PRESETS,
    TRACED_FIELDS,
    Hyperparams,
    TrainConfig,
    validate,
)
from synjax.agents.lanes import LANE_SWITCHES, stack_hyperparams
from synjax.agents.trainer import make_train


def test_defaults_and_presets_validate():
    validate(TrainConfig())
    for name, c in PRESETS.items():
        validate(c)
        assert c.rollout_steps % c.n_envs == 0 and c.rollout_steps % c.minibatch_size == 0, name
    validate(TrainConfig(env_id="CartPole-v1"))  # a gymnax id


@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(minibatch_size=100), "minibatch_size"),  # does not divide 1024
        (dict(rollout_steps=1000, minibatch_size=8), "rollout_steps"),  # not a multiple of 16
        (dict(env_id="NoSuchEnv-v0"), "env_id"),
        (dict(total_steps=-5), "total_steps"),
        (dict(total_steps=0), "total_steps"),
        (dict(total_steps=512), "total_steps"),  # fewer than one update
        (dict(method="dagger"), "method"),
        (dict(n_envs=0), "n_envs"),
        (dict(update_epochs=1.5), "update_epochs"),
        (dict(gamma=1.5), "gamma"),
        (dict(lr=0.0), "lr"),
        (dict(hidden=()), "hidden"),
        (dict(method="ppo_dynamic_bc", eval_interval=0), "eval_interval"),
        (dict(method="static_bc", eval_interval=0), "eval_interval"),
        (dict(eval_interval=-1), "eval_interval"),
        (dict(devices=-1), "devices"),
        (dict(seed_offset=-1), "seed_offset"),
        # Beyond what the program's counters and keys hold: one line, not an OverflowError in jit.
        (dict(seed=2**70), "seed"),
        (dict(seed_offset=2**32), "seed_offset"),
        (dict(total_steps=97_656_250_000_000_000), "total_steps"),
        (dict(on_weak_expert="ignore"), "on_weak_expert"),
    ],
)
def test_validate_names_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"config\.{field}\b"):
        validate(TrainConfig().replace(**changes))


def test_the_advantage_share_of_the_retraining_window_is_checked():
    """A share outside [0, 1], or one where no row comes from the advantage selection, is one
    line naming the value; 'both' and 'advantage' take any share in [0, 1]."""
    for selection in ("both", "advantage"):
        for share in (0.0, 0.5, 1.0):
            validate(TrainConfig(dataset_selection=selection, bc_retrain_advantage_share=share))
    for share, expected in (
        (1.5, "in [0, 1]"),
        (-0.1, "in [0, 1]"),
        (0.5, "0 with dataset_selection 'returns' (no row comes from the advantage selection)"),
    ):
        selection = "returns" if share == 0.5 else "both"
        config = TrainConfig(dataset_selection=selection, bc_retrain_advantage_share=share)
        with pytest.raises(ValueError) as e:
            validate(config)
        assert str(e.value) == f"config.bc_retrain_advantage_share = {share!r}: expected {expected}"


def test_static_bc_needs_no_full_update():
    # static_bc runs no PPO updates, so total_steps below one rollout is fine there.
    validate(TrainConfig(method="static_bc", total_steps=512, eval_interval=512))


def test_hyperparams_are_the_traced_fields():
    c = TrainConfig(lr=1e-3, t_reward=4.0)
    hp = c.hyperparams()
    assert isinstance(hp, Hyperparams)
    for k in TRACED_FIELDS:
        v = getattr(hp, k)
        assert v.dtype == jnp.float32 and v.shape == ()
        np.testing.assert_allclose(float(v), getattr(c, k), rtol=1e-6)
    switches = {
        "ppo_updates",
        "has_expert",
        "grows_dataset",
        "action_target",
        "w3_rule",
        "dataset_selection",
        "action_filter",
        "bc_river_balance",
    }
    # Written out as a class: its fields are the traced fields, then the lane switches.
    assert tuple(Hyperparams.__dataclass_fields__) == TRACED_FIELDS + tuple(LANE_SWITCHES)
    assert set(LANE_SWITCHES) == switches
    # Hyperparams is a pytree (enters jit as arrays).
    assert len(jax.tree.leaves(hp)) == len(TRACED_FIELDS) + len(switches)
    # The lane switches of the method (here the default, ppo_dynamic_bc, soft, beat_expert).
    assert bool(hp.ppo_updates) and bool(hp.has_expert) and bool(hp.grows_dataset)
    assert int(hp.action_target) == 0 and int(hp.w3_rule) == 0
    hp = TrainConfig(method="static_bc", action_target="argmax", w3_switch="never").hyperparams()
    assert not bool(hp.ppo_updates) and bool(hp.has_expert) and not bool(hp.grows_dataset)
    assert int(hp.action_target) == 1 and int(hp.w3_rule) == 2


def test_stack_hyperparams():
    cs = [TrainConfig(lr=1e-4), TrainConfig(lr=3e-4, gamma=0.9), TrainConfig(lr=1e-3)]
    hp = stack_hyperparams(cs)
    assert hp.lr.shape == (3,) and hp.t_reward.shape == (3,)
    np.testing.assert_allclose(np.asarray(hp.lr), [1e-4, 3e-4, 1e-3], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(hp.gamma), [0.99, 0.9, 0.99], rtol=1e-6)
    with pytest.raises(ValueError, match="n_envs"):
        stack_hyperparams([TrainConfig(), TrainConfig(n_envs=8)])
    # Methods differ per lane too (their switches are traced in a program built for them all).
    hp = stack_hyperparams(
        [TrainConfig(), TrainConfig(method="ppo"), TrainConfig(method="static_bc")]
    )
    np.testing.assert_array_equal(np.asarray(hp.has_expert), [True, False, True])
    np.testing.assert_array_equal(np.asarray(hp.ppo_updates), [True, True, False])


def test_demos_sources():
    """'auto' (the default) is the shipped human file on CliffCircular and the scripted
    demonstrator elsewhere; 'human' where none is shipped, or a missing file, fails validation
    naming the field."""
    from synjax.agents.config import validate
    from synjax.data import human_demonstrations_path

    human = human_demonstrations_path("CliffCircular-v0")
    assert TrainConfig().demos == "auto" and TrainConfig().demos_path() == human
    assert TrainConfig(demos="human").demos_path() == human
    assert TrainConfig(demos="scripted").demos_path() is None
    assert TrainConfig(demos=None).demos_path() is None  # older run directories
    assert TrainConfig(env_id="River-v0").demos_path() is None
    assert str(TrainConfig(demos="my.npz").demos_path()) == "my.npz"
    with pytest.raises(ValueError, match=r"config.demos = 'human': expected .*CliffCircular-v0"):
        validate(TrainConfig(env_id="CartPole-v1", demos="human"))
    with pytest.raises(ValueError, match=r"config.demos = 'missing.npz': expected one of"):
        validate(TrainConfig(demos="missing.npz"))


def test_json_round_trip():
    c = TrainConfig(hidden=(32, 16), bc_hidden=(8,), method="ppo_dynamic_bc", demos="x.npz")
    assert TrainConfig.from_json(c.to_json()) == c


def test_derived_sizes():
    c = TrainConfig(total_steps=10_000, n_envs=16, rollout_steps=1024, minibatch_size=64)
    assert (c.n_steps, c.n_minibatches, c.n_updates) == (64, 16, 9)
    assert not TrainConfig(method="ppo").uses_expert and TrainConfig(method="ppo").uses_ppo
    assert (
        TrainConfig(method="static_bc").uses_expert and not TrainConfig(method="static_bc").uses_ppo
    )


# --------------------------------------------------------------------------------- sweep
@pytest.mark.slow  # tests/test_sweep.py runs lanes of other learning rates against their runs alone
def test_vmapped_lr_sweep_matches_separate_runs():
    base = TrainConfig(
        env_id="CliffCircular-v0",
        method="ppo",
        total_steps=1024,
        n_envs=8,
        rollout_steps=256,
        minibatch_size=64,
        update_epochs=2,
        n_eval_episodes=4,
        eval_interval=512,
    )
    configs = [base.replace(lr=3e-4), base.replace(lr=3e-3)]
    hps = stack_hyperparams(configs)
    env, env_params = synjax.make(base.env_id)
    trainer = make_train(base, env, env_params)
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    carry_v, m_v = jax.jit(jax.vmap(trainer))(keys, hps)  # one program for the sweep
    single = jax.jit(trainer)
    results = [single(keys[i], c.hyperparams()) for i, c in enumerate(configs)]
    for i, (carry, m) in enumerate(results):
        for k in m:
            a, b = np.asarray(m_v[k])[i], np.asarray(m[k])
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3, err_msg=k)
        pv = jax.tree.map(lambda x: x[i], carry_v.ppo.params)  # noqa: B023
        for a, b in zip(jax.tree.leaves(pv), jax.tree.leaves(carry.ppo.params), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-4)
    # The two learning rates really train differently.
    p0, p1 = (jax.tree.leaves(r[0].ppo.params)[0] for r in results)
    assert not np.allclose(np.asarray(p0), np.asarray(p1))
    assert np.isfinite(np.asarray(m_v["eval_return"])[:, 1::2]).all()  # evaluations ran


def test_validate_reads_the_config_alone_and_check_env_builds_it():
    """`validate` builds no env (an unknown env option passes it); `check_env` builds the env
    and names `env_kwargs` in its error."""
    from synjax.agents.config import check_env, validate

    config = TrainConfig(env_kwargs=("no_such_option=1",))
    validate(config)
    with pytest.raises(ValueError, match=r"config.env_kwargs = \('no_such_option=1',\): "):
        check_env(config)
    check_env(TrainConfig())


def test_the_config_is_the_union_of_its_three_parts_and_the_trainer_needs_one():
    """`TrainConfig`'s fields are `AlgorithmConfig`'s, `RunConfig`'s and `ClusterConfig`'s, in
    that order and no others; `make_train` builds from the algorithm's part alone and gives the
    same initial carry."""
    import dataclasses

    import jax
    import numpy as np

    import synjax
    from synjax.agents.config import AlgorithmConfig, ClusterConfig, RunConfig
    from synjax.agents.trainer import make_train

    names = lambda cls: [f.name for f in dataclasses.fields(cls)]  # noqa: E731
    assert names(TrainConfig) == names(AlgorithmConfig) + names(RunConfig) + names(ClusterConfig)
    assert {"chunk_updates", "run_dir", "devices"} <= set(names(RunConfig))
    assert {"distributed", "process_id"} <= set(names(ClusterConfig))
    config = TrainConfig(
        method="ppo",
        n_envs=4,
        rollout_steps=64,
        minibatch_size=16,
        run_dir="/nonexistent",
        chunk_updates=3,
    )
    algorithm = config.algorithm()
    assert type(algorithm) is AlgorithmConfig and not hasattr(algorithm, "run_dir")
    env, params = synjax.make(config.env_id)
    key = jax.random.PRNGKey(0)
    a = jax.jit(make_train(algorithm, env, params).init)(key)
    b = jax.jit(make_train(config, env, params).init)(key)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
