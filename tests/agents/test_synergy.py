"""The PPO + BC synergy: the w3 switch, dataset growth and retraining, the four methods end to end.

Each method is compiled once (init + one update, jitted) when a test first asks for it, and
stepped update by update from module-scope fixtures, so the tests can look at every intermediate
carry. The default run compiles PPO+DynamicBC (every switch on) and PPO+StaticBC's init; the
other methods' programs run with the slow set (their twins: test_sweep.py's lanes, test_ppo.py's
chunked run).
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents.config import METHODS, TrainConfig
from synjax.agents.evaluation import EvalProtocol, EvalResult
from synjax.agents.lanes import LaneValues
from synjax.agents.ppo import PPO_METRICS
from synjax.agents.trainer import EVAL_METRICS, make_train

N_UPDATES = 16


def small_config(method: str, **kw) -> TrainConfig:
    base = dict(
        env_id="CliffCircular-v0",
        method=method,
        total_steps=N_UPDATES * 256,
        n_envs=8,
        rollout_steps=256,
        minibatch_size=64,
        update_epochs=2,
        bc_init_epochs=3,
        bc_retrain_epochs=2,
        bc_retrain_latest=500,
        n_demo_episodes=10,
        n_eval_episodes=4,
        eval_interval=512,
        dataset_capacity=4000,
        t_reward=-99.0,
    )
    base.update(kw)
    return TrainConfig(**base)


class Stepper:
    """A trainer with jitted init and update, stepped in Python (one compile each)."""

    def __init__(self, config: TrainConfig):
        env, env_params = synjax.make(config.env_id)
        self.trainer = make_train(config, env, env_params)
        self.init = jax.jit(self.trainer.init)
        lane = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731 (a lane axis of one)

        def update(c, hp, u):
            c, m = self.trainer.run(lane(c), lane(hp), 1, start=u)
            return jax.tree.map(lambda x: x[0], c), jax.tree.map(lambda x: x[:, 0], m)

        self.update = jax.jit(update)

    def roll(self, key, hp=None, n=N_UPDATES):
        hp = self.trainer.config.hyperparams() if hp is None else hp
        carry = self.init(key, hp)
        carries, ms = [carry], []
        for u in range(n):
            carry, m = self.update(carry, hp, u)
            carries.append(carry)
            ms.append(m)
        metrics = {k: np.concatenate([np.asarray(m[k]) for m in ms]) for k in ms[0]}
        return carries, metrics


class OnDemand(dict):
    """A dict that builds a missing entry with `make(key)`: a test compiles only its methods."""

    def __init__(self, make):
        super().__init__()
        self.make = make

    def __missing__(self, key):
        self[key] = value = self.make(key)
        return value


@pytest.fixture(scope="module")
def steppers():
    return OnDemand(lambda m: Stepper(small_config(m)))


@pytest.fixture(scope="module")
def runs(steppers):
    return OnDemand(lambda m: steppers[m].roll(jax.random.PRNGKey(0)))


def first_carry(steppers, method):
    """The carry a run of `method` starts from (`runs[method][0][0]`), compiling only its init."""
    st = steppers[method]
    return st.init(jax.random.PRNGKey(0), st.trainer.config.hyperparams())


# PPO+DynamicBC runs every piece (PPO, the expert, the dataset's growth and retraining), so its
# update compiles in the default run; the other methods' updates (about 25 s of compiling)
# compile in the slow set. Their default twins: test_sweep.py's lanes (static_bc alone and in a
# sweep, its w3, its untouched policy and its expert; ppo_static_bc's static expert and action
# loss) and test_ppo.py's chunked run (PPO alone: no expert, w3 0, determinism, other keys).
FULL_METHOD = "ppo_dynamic_bc"


def methods(*names: str) -> list:
    return [m if m == FULL_METHOD else pytest.param(m, marks=pytest.mark.slow) for m in names]


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(
            np.asarray(x), np.asarray(y), equal_nan=np.issubdtype(np.asarray(x).dtype, np.floating)
        )
        for x, y in zip(la, lb, strict=True)
    )


EVAL_UPDATES = np.arange(N_UPDATES) % 2 == 1  # eval_interval = 2 updates


# ------------------------------------------------------------------------ end to end
@pytest.mark.parametrize("method", methods(*METHODS))
def test_end_to_end_metrics_finite_where_defined(runs, method):
    carries, m = runs[method]
    assert set(m) == set(PPO_METRICS) | set(EVAL_METRICS) | {
        "env_steps",
        "mean_return",
        "mean_length",
        "episodes",
        "w3",
        "params_finite",
    }
    assert (m["params_finite"] == 1).all()
    for k, v in m.items():
        assert v.shape == (N_UPDATES,), k
    np.testing.assert_array_equal(m["env_steps"], 256 * np.arange(1, N_UPDATES + 1))
    ppo_ok = method != "static_bc"
    for k in PPO_METRICS:
        assert (np.isfinite(m[k]) if ppo_ok else np.isnan(m[k])).all(), k
    defined = {
        "eval_return": ppo_ok,
        "eval_length": ppo_ok,
        "expert_eval_return": method != "ppo",
        "expert_eval_length": method != "ppo",
        "dataset_size": method != "ppo",
        "expert_accuracy": method != "ppo",
        "rows_added": True,
        "expert_retrained": True,
    }
    for k in EVAL_METRICS:
        assert np.isnan(m[k][~EVAL_UPDATES]).all(), k  # no evaluation, no value
        at_eval = m[k][EVAL_UPDATES]
        assert (np.isfinite(at_eval) if defined[k] else np.isnan(at_eval)).all(), k
    if ppo_ok:
        assert np.isfinite(m["mean_return"]).all() and (np.diff(m["episodes"]) >= 0).all()
        assert np.isfinite(m["mean_length"]).all()
    else:  # static_bc never steps the training envs
        assert np.isnan(m["mean_return"]).all() and (m["episodes"] == 0).all()
        assert leaves_equal(carries[0].ppo.params, carries[-1].ppo.params)
    assert np.isfinite(m["w3"]).all()
    assert all(leaves_equal(c.evaluation.n_evals, i // 2) for i, c in enumerate(carries))
    for c in carries[1:]:
        for x in jax.tree.leaves((c.ppo.params, c.synergy.expert_params)):
            assert np.isfinite(np.asarray(x)).all()


@pytest.mark.parametrize("method", methods(*METHODS))
def test_deterministic_same_key(steppers, runs, method):
    carries, m = steppers[method].roll(jax.random.PRNGKey(0))
    carries0, m0 = runs[method]
    for k in m0:
        np.testing.assert_array_equal(m[k], m0[k], err_msg=k)
    assert leaves_equal(carries[-1], carries0[-1])


@pytest.mark.parametrize("method", methods("ppo", "ppo_dynamic_bc"))
def test_different_key_differs(steppers, runs, method):
    carries, m = steppers[method].roll(jax.random.PRNGKey(1))
    carries0, m0 = runs[method]
    assert not np.array_equal(m["mean_return"], m0["mean_return"])
    assert not leaves_equal(carries[-1].ppo.params, carries0[-1].ppo.params)


# ------------------------------------------------------------------ method invariants
@pytest.mark.slow
def test_ppo_has_no_expert(runs):
    carries, m = runs["ppo"]
    assert (m["w3"] == 0).all() and (m["action_loss"] == 0).all()
    assert carries[-1].synergy.expert_params is None and carries[-1].synergy.dataset is None
    assert (m["rows_added"][EVAL_UPDATES] == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["static_bc", "ppo_static_bc"])
def test_static_methods_never_change_the_expert(runs, method):
    carries, m = runs[method]
    first = carries[0].synergy
    for c in carries[1:]:
        assert leaves_equal(c.synergy.expert_params, first.expert_params)
        assert leaves_equal(c.synergy.expert_opt_state, first.expert_opt_state)
        assert leaves_equal(c.synergy.dataset, first.dataset)
    assert (m["rows_added"][EVAL_UPDATES] == 0).all()
    assert (m["expert_retrained"][EVAL_UPDATES] == 0).all()
    assert len(set(m["dataset_size"][EVAL_UPDATES].tolist())) == 1


@pytest.mark.parametrize("method", methods("ppo_static_bc", "ppo_dynamic_bc"))
def test_action_loss_only_with_expert(runs, method):
    assert (runs[method][1]["action_loss"] > 0).all()


def expected_w3(m, hp_init, hp_final):
    beat = np.where(EVAL_UPDATES, m["eval_return"] > m["expert_eval_return"], False)
    return np.where(np.maximum.accumulate(beat), hp_final, hp_init)


@pytest.mark.parametrize("method", methods("ppo_static_bc", "ppo_dynamic_bc"))
def test_w3_switch_sequence_in_training(runs, method):
    _, m = runs[method]
    c = small_config(method)
    np.testing.assert_allclose(m["w3"], expected_w3(m, c.w3_init, c.w3_final))


@pytest.mark.slow
def test_static_bc_w3_never_switches(runs):
    _, m = runs["static_bc"]
    assert (m["w3"] == small_config("static_bc").w3_init).all()


def test_dynamic_retrains_exactly_when_rows_added(runs):
    carries, m = runs["ppo_dynamic_bc"]
    ra, rt = m["rows_added"][EVAL_UPDATES], m["expert_retrained"][EVAL_UPDATES]
    np.testing.assert_array_equal(rt, (ra > 0).astype(np.float32))
    assert (ra > 0).any(), "t_reward=-99 should let some trajectories in"
    for i in range(N_UPDATES):
        before, after = carries[i].synergy, carries[i + 1].synergy
        same = leaves_equal(before.expert_params, after.expert_params)
        if EVAL_UPDATES[i] and m["rows_added"][i] > 0:
            assert not same, i
            assert (
                int(after.dataset.next_order) == int(before.dataset.next_order) + m["rows_added"][i]
            )
        else:
            assert same, i
            assert leaves_equal(before.expert_opt_state, after.expert_opt_state)


def test_dynamic_high_t_reward_adds_nothing(steppers, runs):
    st = steppers["ppo_dynamic_bc"]
    hp = st.trainer.config.hyperparams().replace(t_reward=jnp.float32(1e9))
    carries, m = st.roll(jax.random.PRNGKey(0), hp)
    assert (m["rows_added"][EVAL_UPDATES] == 0).all()
    assert (m["expert_retrained"][EVAL_UPDATES] == 0).all()
    for c in carries[1:]:
        assert leaves_equal(c.synergy.expert_params, carries[0].synergy.expert_params)
    assert int(carries[-1].synergy.dataset.next_order) == int(carries[0].synergy.dataset.next_order)
    # The same program with the low threshold did add rows (t_reward is a traced input).
    assert (runs["ppo_dynamic_bc"][1]["rows_added"] > 0).any()


# ------------------------------------------------- the evaluation step, scripted returns
class ScriptedEval:
    """Replaces `EvalProtocol.play`: scripted mean returns, the agent's then the expert's at
    each evaluation (the order of the trainer's policies), for one seed."""

    def __init__(self, agent, expert, T=3, obs_shape=(25,), seed=0):
        self.calls = [[a, e] for a, e in zip(agent, expert, strict=True)]
        self.T, self.obs_shape = T, obs_shape
        self.rng = np.random.default_rng(seed)

    def __call__(self, protocol, keys, groups, *, play=None, record=0):
        n, pair = protocol.n_episodes, self.calls.pop(0)
        assert len(groups) == 2 and jnp.shape(keys)[0] == 2  # one seed: agent, expert
        rets = np.stack(
            [
                np.full(n, r, np.float32) if np.isscalar(r) else np.asarray(r, np.float32)
                for r in pair
            ]
        )
        obs = act = None
        if record:  # distinct real-valued observations: never duplicates
            obs = jnp.asarray(
                self.rng.normal(size=(record, n, self.T) + self.obs_shape), jnp.float32
            )
            act = jnp.asarray(self.rng.integers(0, 5, (record, n, self.T)), jnp.int32)
        valid = np.arange(self.T)[None, :] < np.arange(1, n + 1)[:, None] % (self.T + 1)
        valid = jnp.asarray(np.stack([valid, valid]))
        return EvalResult(
            returns=jnp.asarray(rets),
            lengths=jnp.sum(valid, -1),
            obs=obs,
            actions=act,
            valid=valid,
            iterations=jnp.int32(self.T),
        )


def scripted_evals(monkeypatch, trainer, carry, agent, expert, hp=None):
    """The trainer's evaluation step (eagerly) once per scripted pair of mean returns, from
    `carry`: the carries after each, and their metrics."""
    script = ScriptedEval(agent, expert)
    monkeypatch.setattr(EvalProtocol, "play", lambda self, *a, **kw: script(self, *a, **kw))
    hp = trainer.config.hyperparams() if hp is None else hp
    carries, ms = [], []
    for i in range(len(agent)):
        lane = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731
        carry, m = trainer._evaluate(lane(carry), lane(hp), jax.random.PRNGKey(i)[None], None)
        carry, m = jax.tree.map(lambda x: x[0], (carry, m))
        carries.append(carry)
        ms.append(m)
    assert not script.calls, "every scripted evaluation used"
    return carries, ms


@pytest.mark.parametrize(
    "agent,expert,switch_at",
    [
        ([-50, -40, -10, -60, -70], [-30, -30, -30, -5, 0], 2),  # fires at the 3rd eval, stays
        ([-30, -29, -90], [-30, -30, -30], 1),  # a tie does not switch; strictly better does
        ([-50, -40], [-30, -30], None),
        ([5, -90], [0, 0], 0),
    ],
)
def test_w3_switch_fires_once_at_first_win(monkeypatch, steppers, agent, expert, switch_at):
    trainer = steppers["ppo_static_bc"].trainer
    carry = first_carry(steppers, "ppo_static_bc")
    state = carry.synergy
    c = trainer.config
    carries, ms = scripted_evals(monkeypatch, trainer, carry, agent, expert)
    for i, (after, m) in enumerate(zip(carries, ms, strict=True)):
        s, ev = after.synergy, after.evaluation
        on = switch_at is not None and i >= switch_at
        assert bool(s.switched) == on, i
        np.testing.assert_allclose(float(s.w3), c.w3_final if on else c.w3_init)
        assert float(m["eval_return"]) == agent[i] and float(m["expert_eval_return"]) == expert[i]
        assert float(ev.best_agent_return) == max(agent[: i + 1])
        assert float(s.best_expert_return) == max(expert[: i + 1])
        assert int(ev.n_evals) == int(carry.evaluation.n_evals) + i + 1
        assert leaves_equal(s.expert_params, state.expert_params)
        # the best agent weights are the carry's parameters (they do not change here)
        assert leaves_equal(ev.best_agent_params, carry.ppo.params)


def test_w3_switch_modes(monkeypatch, steppers):
    base = steppers["ppo_static_bc"].trainer
    carry = first_carry(steppers, "ppo_static_bc")
    hp = base.config.hyperparams().replace(w3_switch_return=jnp.float32(-20.0))

    def with_switch(rule):  # the trainer of a program built for that rule alone
        config = base.config.replace(w3_switch=rule)
        trainer = copy.copy(base)
        trainer.config, trainer.lanes = config, LaneValues.of([config])
        trainer.expert = dataclasses.replace(base.expert, config=config, lanes=trainer.lanes)
        return trainer

    thr = with_switch("threshold")
    carries, _ = scripted_evals(monkeypatch, thr, carry, [-50, -10, -90], [0, 0, 0], hp)
    assert [bool(c.synergy.switched) for c in carries] == [False, True, True]
    never = with_switch("never")
    carries, _ = scripted_evals(monkeypatch, never, carry, [50, 60], [0, 0])
    assert all(float(c.synergy.w3) == base.config.w3_init for c in carries)


def test_evaluation_grows_and_retrains_only_above_t_reward(monkeypatch, steppers):
    trainer = steppers["ppo_dynamic_bc"].trainer
    carry = first_carry(steppers, "ppo_dynamic_bc")
    state = carry.synergy
    n = trainer.config.n_eval_episodes  # 4 episodes of lengths 1, 2, 3, 0 (T = 3)
    # Returns: only episodes 1 and 2 (lengths 2 and 3) beat t_reward = -99.
    carries, ms = scripted_evals(
        monkeypatch, trainer, carry, [[-100, -50, 0, -99], [-100] * n], [-100, -100]
    )
    s1, s2 = (c.synergy for c in carries)
    assert float(ms[0]["rows_added"]) == 5 and float(ms[0]["expert_retrained"]) == 1
    # With dedup, the first append also drops the demonstrations' own duplicate transitions.
    d = state.dataset
    n = int(d.size())
    demo_rows = np.concatenate(
        [np.asarray(d.obs[:n]).reshape(n, -1), np.asarray(d.act[:n]).reshape(n, -1)], axis=1
    )
    n_unique = len(np.unique(demo_rows, axis=0))
    assert int(s1.dataset.size()) == n_unique + 5
    assert int(s1.dataset.next_order) == int(d.next_order) + 5
    assert not leaves_equal(s1.expert_params, state.expert_params)
    assert float(ms[1]["rows_added"]) == 0 and float(ms[1]["expert_retrained"]) == 0
    assert leaves_equal(s2.expert_params, s1.expert_params)
    assert leaves_equal(s2.expert_opt_state, s1.expert_opt_state)
    # The expert evaluated at an evaluation is the one before that evaluation's retraining.
    assert float(ms[0]["dataset_size"]) == int(s1.dataset.size())


def test_eval_due_boundaries():
    # eval_interval not a multiple of rollout_steps: an update evaluates when a boundary
    # (300, 600, ...) falls in (steps before, steps after]. Building a ppo trainer is cheap.
    c = small_config("ppo", eval_interval=300)
    env, env_params = synjax.make(c.env_id)
    trainer = make_train(c, env, env_params)
    due = [bool(trainer.eval_due(jnp.int32(u))) for u in range(8)]
    # Updates end at 256, 512, ..., 2048: boundaries 300, 600, 900, 1200, 1500, 1800, 2100.
    assert due == [False, True, True, True, True, True, False, True]
    never = make_train(c.replace(eval_interval=0), env, env_params)
    assert not any(bool(never.eval_due(jnp.int32(u))) for u in range(8))
