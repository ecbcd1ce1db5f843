"""The paper's next steps as parts of the trainer: transitions selected by advantage, the w3
rules, the per-state action-loss filter (hand-made inputs), and one short program of them."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from synjax.agents.config import TrainConfig, validate
from synjax.agents.evaluation import EvalResult
from synjax.agents.lanes import LaneValues
from synjax.agents.networks import ActionSpec
from synjax.agents.synergy import ExpertSetup, SynergyState, top_advantage_mask, w3_switched
from synjax.data import buffer


def test_top_advantage_mask_picks_exactly_the_best_rows():
    adv = jnp.array([0.5, -1.0, 2.0, 2.0, 0.1, 3.0, -0.2, 1.0])
    pick = lambda frac, low: np.flatnonzero(np.asarray(top_advantage_mask(adv, frac, low)))
    np.testing.assert_array_equal(pick(0.5, -np.inf), [2, 3, 5, 7])  # floor(0.5 * 8) = 4 rows
    np.testing.assert_array_equal(pick(0.3, -np.inf), [2, 5])  # floor(2.4) = 2: ties by position
    np.testing.assert_array_equal(pick(0.5, 1.5), [2, 3, 5])  # and above adv_min
    np.testing.assert_array_equal(pick(1.0, 0.0), [0, 2, 3, 4, 5, 7])  # every positive one
    assert pick(0.1, -np.inf).size == 0  # floor(0.8) = 0 rows
    ties = jnp.ones(6)
    np.testing.assert_array_equal(
        np.flatnonzero(np.asarray(top_advantage_mask(ties, 0.5, 0.0))), [0, 1, 2]
    )


def _run_rule(rule, sequence, **fields):
    hp = TrainConfig(**fields).hyperparams()
    switched, out = jnp.bool_(False), []
    for agent, expert in sequence:
        switched = w3_switched(rule, switched, jnp.float32(agent), jnp.float32(expert), hp)
        out.append(bool(switched))
    return out


SEQUENCE = [(-5, 0), (1, 0.5), (3, 0), (0, 0.8), (1, 1.5), (0, 4), (6, 4.5), (np.nan, 0)]


def test_w3_rules_on_a_hand_made_evaluation_sequence():
    # beat_expert: for good at the first evaluation the agent is ahead.
    assert _run_rule("beat_expert", SEQUENCE) == [False, True, True, True, True, True, True, True]
    # threshold: for good once the agent's return passes w3_switch_return.
    assert _run_rule("threshold", SEQUENCE, w3_switch_return=2.0) == [False, False] + [True] * 6
    # follow, margin 1: the agent must lead by more than 1 (0.5 is not enough), the expert
    # likewise to bring the loss back; within the margin nothing changes, NaN changes nothing.
    assert _run_rule("follow", SEQUENCE, w3_hysteresis=1.0) == [
        False,
        False,
        True,
        True,
        True,
        False,
        True,
        True,
    ]
    # margin 0: follows every comparison.
    assert _run_rule("follow", SEQUENCE, w3_hysteresis=0.0) == [
        False,
        True,
        True,
        False,
        False,
        False,
        True,
        True,
    ]


def _setup(multi: bool, filters=("advantage",)):
    spec = ActionSpec((3, 3), True) if multi else ActionSpec((5,), False)
    lanes = LaneValues(
        methods=frozenset({"ppo_static_bc"}),
        action_targets=frozenset({"soft"}),
        w3_switches=frozenset({"beat_expert"}),
        action_filters=frozenset(filters),
    )
    return ExpertSetup(
        config=TrainConfig(),
        env=None,
        env_params=None,
        action_spec=spec,
        network=None,
        demo_obs=None,
        demo_act=None,
        lanes=lanes,
    )


def test_the_retraining_window_keeps_advantage_rows_an_evaluation_pushes_out():
    """A rollout's top-advantage rows (24-27), then an evaluation's 10 rows above T_reward
    (0-9) into a window of 8: at share 0 the window is the evaluation's newest rows alone (the
    measured identity of the two DynamicBC lanes); at 0.5 half of it is the advantage rows."""
    config = TrainConfig(dataset_selection="both", bc_retrain_latest=8, dataset_capacity=64)
    lanes = LaneValues(
        methods=frozenset({"ppo_dynamic_bc"}),
        action_targets=frozenset({"soft"}),
        w3_switches=frozenset({"beat_expert"}),
        dataset_selections=frozenset({"both"}),
    )
    setup = ExpertSetup(
        config=config,
        env=None,
        env_params=None,
        action_spec=ActionSpec((5,), False),
        network=None,
        demo_obs=None,
        demo_act=None,
        lanes=lanes,
    )
    demos = np.array([[100.0], [101.0]], np.float32)
    state = SynergyState(
        w3=jnp.float32(1.0),
        switched=jnp.bool_(False),
        expert_params=None,
        expert_opt_state=None,
        dataset=buffer.from_demonstrations(demos, np.zeros(2), config.dataset_capacity),
        expert_accuracy=jnp.float32(0.0),
        best_expert_params=None,
        best_expert_return=jnp.float32(0.0),
        rows_pending=jnp.int32(0),
    )
    hp = config.replace(adv_top_fraction=0.5).hyperparams()
    evaluation = EvalResult(
        returns=jnp.full((2,), 20.0),  # above t_reward 18
        lengths=jnp.full((2,), 5),
        obs=jnp.arange(10.0).reshape(2, 5, 1),
        actions=jnp.zeros((2, 5), jnp.int32),
        valid=jnp.ones((2, 5), bool),
    )

    @jax.jit
    def rollout_then_evaluation(state):
        obs, act = jnp.arange(20.0, 28.0)[:, None], jnp.zeros(8, jnp.int32)
        state = setup.add_top_advantage(state, obs, act, jnp.arange(8.0), hp)
        state, m = setup._grow_and_retrain(state, evaluation, hp, None, True, retrain=False)
        windows = [
            setup._retraining_window(state.dataset, hp.replace(bc_retrain_advantage_share=s))
            for s in (jnp.float32(0.0), jnp.float32(0.5))
        ]
        return state.dataset, m["rows_added"], windows

    ds, rows_added, windows = rollout_then_evaluation(state)
    assert float(rows_added) == 14  # 4 by advantage, 10 by returns
    window = lambda idx, ok: np.asarray(ds.obs)[np.asarray(idx)[np.asarray(ok)], 0].tolist()  # noqa: E731
    assert window(*windows[0]) == [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0]
    assert window(*windows[1]) == [27.0, 26.0, 25.0, 24.0, 9.0, 8.0, 7.0, 6.0]
    valid = np.asarray(ds.valid)
    chosen = np.asarray(ds.obs)[valid & np.asarray(ds.by_advantage), 0]
    assert sorted(chosen.tolist()) == [24.0, 25.0, 26.0, 27.0]


def test_action_filter_keeps_the_states_where_the_expert_looks_better():
    setup = _setup(multi=False)
    logits = jnp.log(jnp.array([[0.7, 0.1, 0.1, 0.05, 0.05]] * 4 + [[0.1, 0.1, 0.6, 0.1, 0.1]]))
    action = jnp.array([0, 0, 3, 3, 2])  # agrees, agrees, differs, differs, agrees
    adv = jnp.array([1.0, -1.0, 1.0, -1.0, 0.0])
    hp = TrainConfig(action_filter="advantage").hyperparams()
    w = setup.action_filter_weights(logits, action, adv, hp)
    np.testing.assert_array_equal(w, [1, 0, 0, 1, 0])
    # Multi-discrete: the expert's choice is agreed with only where every branch is.
    setup = _setup(multi=True)
    logits = jnp.log(jnp.array([[0.8, 0.1, 0.1, 0.1, 0.8, 0.1]] * 3))  # choice (0, 1)
    action = jnp.array([[0, 1], [0, 2], [1, 1]])
    adv = jnp.array([0.5, -0.5, 0.5])
    np.testing.assert_array_equal(setup.action_filter_weights(logits, action, adv, hp), [1, 1, 0])
    # A program without the filter has no weights at all; a mixed one weighs 'none' lanes 1.
    assert (
        _setup(multi=False, filters=("none",)).action_filter_weights(logits, action, adv, hp)
        is None
    )
    mixed = _setup(multi=True, filters=("none", "advantage"))
    none_hp = TrainConfig(action_filter="none").hyperparams()
    np.testing.assert_array_equal(
        mixed.action_filter_weights(logits, action, adv, none_hp), [1, 1, 1]
    )


@pytest.mark.parametrize(
    "field, value, expected",
    [
        ("adv_top_fraction", 1.5, "in [0, 1]"),
        ("w3_hysteresis", -1.0, ">= 0"),
        ("dataset_selection", "best", "one of"),
        ("obs_history", 0, "a positive int"),
        ("action_history", -1, "a non-negative int"),
    ],
)
def test_bad_values_are_named(field, value, expected):
    with pytest.raises(
        ValueError, match=re.escape(f"config.{field} = {value!r}: expected {expected}")
    ):
        validate(TrainConfig(**{field: value}))
