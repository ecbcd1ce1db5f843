"""The scripted CliffCircular demonstrator (synjax.data.cliff_demonstrator)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from synjax.data import Demonstrations
from synjax.data.cliff_demonstrator import (
    DemonstratorConfig,
    cliff_episode_stats,
    demonstrator_action,
    generate_demonstrations,
)
from synjax.envs.cliff_circular import EnvParams, EnvState, make_state

PARAMS = EnvParams()
PERFECT = DemonstratorConfig(p_mistake=0.0, p_slip=0.0)


@pytest.fixture(scope="module")
def demos_key0() -> tuple[Demonstrations, np.ndarray]:
    return generate_demonstrations(jax.random.key(0), 100, return_directions=True)


def test_generates_100_valid_episodes_in_one_call(demos_key0):
    demos, clockwise = demos_key0
    assert isinstance(demos, Demonstrations)
    assert demos.n_episodes == 100
    np.testing.assert_array_equal(np.unique(demos.episode), np.arange(100))
    lengths = demos.episode_lengths()
    assert lengths.min() >= 1 and lengths.max() <= 128 and lengths.sum() == demos.n_steps
    assert demos.obs.shape == (demos.n_steps, 25) and demos.obs.dtype == np.float32
    assert set(np.unique(demos.obs)) <= {0.0, 1.0}
    assert (demos.obs[:, 12] == 0).all()  # the agent never stands on a cliff before acting
    assert demos.act.min() >= 0 and demos.act.max() <= 4
    assert set(np.unique(demos.rew)) <= {-100.0, 0.0, 1.0, 2.0, 3.0}
    # every episode ends by a fall, a full lap or the time limit
    returns = demos.episode_returns()
    last = np.flatnonzero(demos.done)
    ended = (demos.rew[last] == -100) | (returns == 20) | (lengths == 128)
    assert ended.all()
    assert (returns <= 20).all()
    # mostly clockwise, both directions present
    assert 60 <= clockwise.sum() <= 97


def test_deterministic_for_a_key(demos_key0):
    demos, _ = demos_key0
    again = generate_demonstrations(jax.random.key(0), 100)
    other = generate_demonstrations(jax.random.key(1), 100)
    for k in ("obs", "act", "rew", "done", "episode"):
        np.testing.assert_array_equal(getattr(again, k), getattr(demos, k))
    assert other.n_steps != demos.n_steps or not np.array_equal(other.act, demos.act)


def test_statistics_human_like():
    # Measured: keys 0-9 give means 17.6-20.0, 98-100 full, 0-2 falls per 100 episodes.
    # A uniformly random policy gets about -97.
    for seed in (0, 1, 2):
        stats = cliff_episode_stats(generate_demonstrations(jax.random.key(seed), 100))
        assert stats["mean_return"] > 15.0, stats
        assert stats["full"] >= 90, stats
        assert stats["falls"] <= 5, stats
        assert stats["mean_length"] < 40, stats


def test_errors_are_the_only_source_of_failure_and_can_be_fatal():
    perfect = cliff_episode_stats(generate_demonstrations(jax.random.key(3), 100, PERFECT))
    assert perfect["full"] == 100 and perfect["mean_return"] == 20.0
    sloppy = cliff_episode_stats(
        generate_demonstrations(jax.random.key(3), 100, DemonstratorConfig(p_slip=0.2))
    )
    assert sloppy["falls"] >= 10  # blind wrong moves walk off cliffs
    careful = cliff_episode_stats(
        generate_demonstrations(jax.random.key(3), 100, DemonstratorConfig(0.3, p_slip=0.0))
    )
    assert careful["falls"] == 0  # safe mistakes never enter a cliff in view
    assert careful["mean_length"] > perfect["mean_length"]


def _state(pos, visited=(), extra=(), time=1) -> EnvState:
    return make_state(pos, extra=extra, visited=visited, time=time)


_act = jax.jit(demonstrator_action)


def _actions(state, clockwise, n=20, config=PERFECT) -> set[int]:
    keys = jax.random.split(jax.random.key(0), n)
    acts = jax.vmap(lambda k: _act(k, state, PARAMS, config, clockwise))(keys)
    return set(np.asarray(acts).tolist())


def test_policy_follows_the_track_and_steps_around_visible_cliffs():
    # at (3,4) = track 1, cells 0 and 1 credited: clockwise goes right to (3,5) = track 2
    s = _state((3, 4), visited=(0, 1))
    assert _actions(s, True) == {2}
    # counter-clockwise: the next uncredited cell is 19 at (4,3): via (3,3) or (4,4)
    assert _actions(s, False) <= {3, 4}
    # a visible extra cliff on track cell 2: credit it from beside, never step right
    s = _state((3, 4), visited=(0, 1), extra=[(3, 5)])
    assert _actions(s, True) <= {1, 3}
    # an extra cliff out of view (3 cells away) is not known: it plans straight through
    s = _state((3, 3), visited=(0,), extra=[(3, 6)])
    assert _actions(s, True) == {2}
    # at the start nothing is credited: it leaves its own cell for the end of the lap
    s = _state((4, 4), time=0)
    assert _actions(s, True) <= {1, 2}  # towards track 2 at (3,5)
    assert _actions(s, False) <= {3, 4}  # towards track 18 at (5,3)


def test_mistakes_avoid_visible_cliffs_but_slips_do_not():
    s = _state((4, 5), visited=(0, 1, 2))  # inner ring, the centre block below
    below = 3
    careful = DemonstratorConfig(p_mistake=1.0, p_slip=0.0)
    assert below not in _actions(s, True, n=200, config=careful)
    blind = DemonstratorConfig(p_mistake=0.0, p_slip=1.0)
    acts = _actions(s, True, n=200, config=blind)
    assert below in acts and 0 not in acts
