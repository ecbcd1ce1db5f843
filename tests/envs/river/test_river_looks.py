"""Randomized looks: the canonical look by default, every field changes the picture, draws per
reset and deterministic, bad ranges refused."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents.config import TrainConfig
from synjax.agents.evaluation import EvalProtocol
from synjax.agents.networks import ActionSpec
from synjax.envs.river import looks
from synjax.registry import evaluation_params

SIZE = 32
ENV, PARAMS = synjax.make("River-v0", img_size=SIZE)
_, RANDOM = synjax.make("River-v0", img_size=SIZE, randomize=True)
RIVER = ENV.river
RESET = jax.jit(ENV.reset_state)


def _pose(i=30, alt=4.0):
    t = RIVER.tangents[i, [0, 2]]
    p = RIVER.points[i, [0, 2]]
    return ENV.make_state(p[0], p[1], alt, np.degrees(np.arctan2(t[0], t[1])))


@jax.jit
def _render_looks(state, batch):
    """Frames of one pose under a batch of looks (leading axis)."""
    return jax.vmap(lambda look: ENV.render(state.replace(look=look), PARAMS))(batch)


def _stack(items):
    return jax.tree.map(lambda *v: jnp.stack(v), *items)


def test_canonical_by_default_and_random_on_request():
    assert PARAMS.looks is None
    assert RESET(jax.random.PRNGKey(0), PARAMS).look is None
    state = RESET(jax.random.PRNGKey(0), RANDOM)
    for name, (_, (low, high), _) in looks.FIELDS.items():
        value = np.asarray(getattr(state.look, name))
        assert np.all((value >= low) & (value <= high)), (name, value)
    # The start itself is the canonical reset's: the look has a key of its own.
    plain = RESET(jax.random.PRNGKey(0), PARAMS)
    for name in ("pos", "alt", "yaw"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(state, name))
    assert ENV.observation_space(RANDOM).shape == (SIZE, SIZE, 3)


def test_each_field_is_drawn_from_a_key_of_its_own():
    """`draw_look` draws every field in one batched call: the values of one call a field."""
    key, ranges = jax.random.PRNGKey(7), looks.look_ranges()
    look = looks.draw_look(key, ranges)
    keys = jax.random.split(key, len(looks.FIELDS) + 1)
    for k, name in zip(keys, looks.FIELDS, strict=False):
        low, high = np.asarray(getattr(ranges, name))
        shape = (3,) if name in looks.COLOUR_FIELDS else ()
        alone = jax.random.uniform(k, shape, minval=low, maxval=high)
        np.testing.assert_array_equal(np.asarray(getattr(look, name)), np.asarray(alone))
    assert int(look.noise_seed) == int(jax.random.bits(keys[-1], (), jnp.uint32))


@functools.cache
def _variants():
    """Frames of one pose in the identity look, then with each field alone at the end of its
    default range farther from the canonical value: (names, frames (1 + fields, H, W, 3))."""
    base = looks.identity_look()
    variants, names = [base], []
    for name, (canonical, (low, high), _) in looks.FIELDS.items():
        far = low if abs(low - canonical) > abs(high - canonical) else high
        value = jnp.full(np.shape(getattr(base, name)), far, jnp.float32)
        variants.append(base.replace(**{name: value}))
        names.append(name)
    return names, np.asarray(_render_looks(_pose(), _stack(variants))).astype(int)


def test_identity_look_renders_as_the_canonical_camera():
    canonical = np.asarray(jax.jit(lambda s: ENV.render(s, PARAMS))(_pose())).astype(int)
    diff = np.abs(canonical - _variants()[1][0])
    # float32 rays and tables against the canonical float64 ones: a level here and there.
    assert diff.mean() < 0.5 and np.mean(diff <= 2) > 0.99, (diff.mean(), diff.max())


def test_every_field_changes_the_picture():
    names, frames = _variants()
    moved = {n: float(np.abs(f - frames[0]).mean()) for n, f in zip(names, frames[1:], strict=True)}
    assert all(v > 0.5 for v in moved.values()), moved
    # Water's tint changes the water (the bottom rows), the sky's the top rows most.
    water = names.index("water_rgb") + 1
    sky = names.index("sky_rgb") + 1
    bottom, top = slice(-SIZE // 4, None), slice(0, SIZE // 6)
    assert (
        np.abs(frames[water][bottom] - frames[0][bottom]).mean()
        > np.abs(frames[water][top] - frames[0][top]).mean()
    )
    assert (
        np.abs(frames[sky][top] - frames[0][top]).mean()
        > np.abs(frames[sky][bottom] - frames[0][bottom]).mean()
    )


def test_looks_are_per_reset_deterministic_and_kept_through_an_episode():
    step = jax.jit(ENV.step_lazy)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    a, b, c = RESET(keys[0], RANDOM), RESET(keys[0], RANDOM), RESET(keys[1], RANDOM)
    assert jax.tree.all(jax.tree.map(jnp.array_equal, a.look, b.look))
    assert not np.allclose(a.look.water_rgb, c.look.water_rgb)
    forward = jnp.array([1, 1, 0, 1])
    obs, moved, _, terminated, truncated, _ = step(jax.random.PRNGKey(5), a, forward, RANDOM)
    again = step(jax.random.PRNGKey(5), b, forward, RANDOM)[0]
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(again))
    assert not bool(terminated | truncated)
    assert jax.tree.all(jax.tree.map(jnp.array_equal, moved.look, a.look))
    # At the time limit the episode ends and the next one draws a new look.
    last = a.replace(time=jnp.int32(RANDOM.max_steps_in_episode - 1))
    _, fresh, _, _, truncated, _ = step(jax.random.PRNGKey(5), last, forward, RANDOM)
    assert bool(truncated) and not np.allclose(fresh.look.fog_dist, a.look.fog_dist)


@pytest.mark.parametrize(
    ("randomize", "named"),
    [
        ({"fog_dist": (300.0, 50.0)}, "fog_dist"),
        ({"gamma": (math.nan, 1.0)}, "gamma"),
        ({"pitch_deg": (-50.0, 0.0)}, "pitch_deg"),
        ({"colour": (0.5, 1.0)}, "colour"),
        ({"noise": (0.1, 0.2, 0.3)}, "noise"),
        ("yes", "randomize"),
    ],
)
def test_bad_ranges_are_refused_naming_the_field(randomize, named):
    with pytest.raises(ValueError, match=named):
        synjax.make("River-v0", img_size=SIZE, randomize=randomize)


def test_a_fixed_value_and_no_camera_in_state_mode():
    _, params = synjax.make("River-v0", img_size=SIZE, randomize={"fog_dist": 80.0})
    np.testing.assert_array_equal(params.looks.fog_dist, [80.0, 80.0])
    with pytest.raises(ValueError, match="state"):
        synjax.make("River-v0", obs_mode="state", randomize=True)


def test_evaluations_see_the_canonical_look():
    assert evaluation_params(RANDOM).looks is None and evaluation_params(PARAMS) == PARAMS
    spec = ActionSpec.of(ENV.action_space(RANDOM))
    assert EvalProtocol.of(TrainConfig(), ENV, RANDOM, spec).env_params.looks is None
    _, latent = synjax.make("River-v0", obs_mode="latent", randomize=True)
    assert latent.inner.looks is not None and evaluation_params(latent).inner.looks is None
