"""A scripted river pilot: a human-like, imperfect stand-in for the person at the keyboard.

It builds on the centreline follower (`follower.py`) but presses one key a step, the most
urgent, now and then a second key or a wrong one (`PilotConfig`). Its priorities, margins and
safety look: docs/river_demos.md, "The pilot".
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from synjax.envs.river import follower
from synjax.envs.river.env import ALT_MAX, ALT_MIN, HEADING_LIMIT_DEG, EnvState, RiverEnv, wrap_deg

__all__ = ["PilotConfig", "pilot_action", "pilot_intent"]

NOTHING = 1


@struct.dataclass
class PilotConfig:
    """Settings of the scripted pilot (all traced except none: one compile serves them all).

    Attributes:
        p_wrong_key: per-step probability of a random single key instead of the planned one.
        p_two_keys: per-step probability of pressing the two most urgent keys together.
        lookahead_m: distance of the steering point along the centreline.
        yaw_tol_deg: heading error (to the steering point) above which it turns.
        lateral_frac: offset from the centreline, as a fraction of the width, above which it
            side-steps back.
        alt_low, alt_high: its safe altitude band (m above the water; the volume is (1, 15)).
        under_margin: under a deck it stays at or below `deck bottom - under_margin` (so that
            one wrong "up" still clears the deck's bottom by 0.25 m plus the 0.25 m half box).
        over_margin: over a deck it stays at or above `deck top + over_margin`.
        bridge_clearance_m: along-river distance to a deck's edge within which the bridge band
            applies.
    """

    p_wrong_key: float = 0.03
    p_two_keys: float = 0.05
    lookahead_m: float = follower.LOOKAHEAD_M
    yaw_tol_deg: float = 10.0
    lateral_frac: float = 0.25
    alt_low: float = 2.5
    alt_high: float = 12.5
    under_margin: float = 2.0
    over_margin: float = 1.5
    bridge_clearance_m: float = follower.BRIDGE_CLEARANCE_M


def _one_key(branch: jax.Array, value: jax.Array) -> jax.Array:
    return jnp.full((4,), NOTHING, jnp.int32).at[branch].set(value.astype(jnp.int32))


def pilot_intent(
    env: RiverEnv, state: EnvState, config: PilotConfig, params: Any = None
) -> dict[str, jax.Array]:
    """What each branch wants, from the true pose: keys (4,) int32 and urgency (4,) float32.

    Urgency 0 means the branch wants nothing; the forward branch always wants "forward" at the
    lowest positive urgency. Also returns the terms it used (for tests and plots). A river
    bank's `env` needs its `params`.
    """
    env = env.river_env(state, params)
    p = jnp.asarray(env._p_xz[:-1])
    n_pts = env.n_segments
    i = jnp.argmin(env.distinct(jnp.sum((p - state.pos) ** 2, axis=-1)))
    t_yaw = jnp.asarray(env._t_yaw[:-1])
    downstream = jnp.cos(jnp.radians(state.yaw - t_yaw[i])) >= 0.0
    seg_mean = env._seg_mean
    step = jnp.maximum(1, jnp.round(config.lookahead_m / seg_mean)).astype(jnp.int32)
    j = jnp.where(downstream, i + step, i - step) % n_pts
    to = p[j] - state.pos
    err = wrap_deg(jnp.degrees(jnp.arctan2(to[0], to[1])) - state.yaw)
    yaw_key = jnp.where(err > 0, 2, 0)
    yaw_urg = jnp.where(jnp.abs(err) > config.yaw_tol_deg, 2.0, 0.0)

    n = jnp.asarray(env._n_xz[:-1])[i]
    off = jnp.dot(state.pos - p[i], n)
    width = jnp.asarray(env._widths[:-1])[i]
    rad = jnp.radians(state.yaw)
    right = jnp.stack([jnp.cos(rad), -jnp.sin(rad)])
    push = -off * jnp.dot(n, right)  # > 0: move right to get back
    side_key = jnp.where(push > 0, 2, 0)
    side_urg = jnp.where(jnp.abs(off) > config.lateral_frac * width, 1.0, 0.0)

    lo = jnp.asarray(config.alt_low, jnp.float32)
    hi = jnp.asarray(config.alt_high, jnp.float32)
    near_any = jnp.asarray(False)
    for box, is_deck in follower.decks(env):
        d = state.pos - box[np.array([0, 2])]
        across = jnp.abs(jnp.dot(d, box[6:8]))
        along = jnp.abs(jnp.dot(d, jnp.stack([box[7], -box[6]])))
        near = (along < box[5] + config.bridge_clearance_m) & (across < box[3] + 1.0) & is_deck
        beneath = (along < box[5] + 0.5) & (across < box[3] + 0.5)
        bottom = box[1] - box[4] - env.y_water
        top = box[1] + box[4] - env.y_water
        under = (state.alt <= bottom - 1.0) | (beneath & (state.alt < bottom))
        lo = jnp.where(near & ~under, jnp.maximum(lo, top + config.over_margin), lo)
        hi = jnp.where(near & under, jnp.minimum(hi, bottom - config.under_margin), hi)
        near_any = near_any | near
    alt_key = jnp.where(state.alt < lo, 0, 2)
    alt_urg = jnp.where((state.alt < lo) | (state.alt > hi), 3.0, 0.0)

    keys = jnp.stack([alt_key, yaw_key, jnp.int32(0), side_key]).astype(jnp.int32)
    urgency = jnp.stack([alt_urg, yaw_urg, jnp.float32(0.5), side_urg]).astype(jnp.float32)
    return {
        "keys": keys,
        "urgency": urgency,
        "heading_error": err,
        "offset": off,
        "width": width,
        "band": jnp.stack([lo, hi]),
        "near_bridge": near_any,
        "downstream": downstream,
        "nearest": i,
    }


def _ok(env: RiverEnv, state: EnvState, action: jax.Array) -> jax.Array:
    """Whether `action`'s next pose is in the volume, clear of the bridges and well headed."""
    xz, alt, yaw = env.move(state, action)
    band = (alt > ALT_MIN) & (alt < ALT_MAX)
    i1, i2 = env.nearest_pair(xz)
    heading = ~env.adjacent(i1, i2) | (env.angle_to_line(yaw, i1, i2) <= HEADING_LIMIT_DEG - 5.0)
    return band & env.inside_polygon(xz) & ~env.bridge_hit(xz, alt, yaw) & heading


def _safe_keys(
    env: RiverEnv, state: EnvState, planned: jax.Array, keys: jax.Array, order: jax.Array
) -> jax.Array:
    """`planned` if safe, else the first safe single key: the branches' wanted keys in order
    of urgency, then a turn either way, then a side-step either way; else `planned`."""
    wanted = jax.vmap(lambda b: _one_key(b, keys[b]))(order)
    others = jnp.stack(
        [_one_key(jnp.int32(1), jnp.int32(v)) for v in (0, 2)]
        + [_one_key(jnp.int32(3), jnp.int32(v)) for v in (0, 2)]
    )
    cands = jnp.concatenate([planned[None], wanted, others])
    good = jax.vmap(lambda a: _ok(env, state, a))(cands)
    k = jnp.where(jnp.any(good), jnp.argmax(good), 0)
    return cands[k]


def pilot_action(
    key: jax.Array,
    state: EnvState,
    env: RiverEnv,
    params=None,
    config: PilotConfig = PilotConfig(),  # noqa: B008  (immutable)
) -> jax.Array:
    """The pilot's MultiDiscrete action (int32 (4,)) for one unbatched river `EnvState`.

    Pure and jittable; `vmap` it over states and keys. `env` is the `RiverEnv` whose geometry
    the state lives in, or a river bank with its `params` (the pilot reads only the true pose
    and its river).
    """
    env = env.river_env(state, params)
    k_two, k_wrong, k_branch, k_val = jax.random.split(key, 4)
    it = pilot_intent(env, state, config)
    keys, urgency = it["keys"], it["urgency"]
    order = jnp.argsort(-urgency, stable=True)  # ties: altitude, yaw, forward, sideways
    first, second = order[0], order[1]
    action = _one_key(first, keys[first])
    # Two keys: the second most urgent as well (when it wants something); never "forward"
    # with a big turn still to make.
    big_turn = jnp.abs(it["heading_error"]) > follower.TURN_IN_PLACE_DEG
    two = (
        (jax.random.uniform(k_two) < config.p_two_keys)
        & (urgency[second] > 0)
        & ~((second == 2) & big_turn)
    )
    action = jnp.where(two, action.at[second].set(keys[second]), action)
    action = _safe_keys(env, state, action, keys, order)

    def near_the_seam():  # short segments at the seam (the reference file): the follower's
        n_pts = env.n_segments
        i = it["nearest"]
        seam = (i <= follower.SEAM_WINDOW) | (i >= n_pts - follower.SEAM_WINDOW)
        target = 0.5 * (it["band"][0] + jnp.minimum(it["band"][1], config.alt_low + 2.0))
        return jnp.where(seam, follower.follower_action(env, state, target), action)

    action = follower.with_care(follower.needs_care(env), near_the_seam, action)
    wrong = _one_key(
        jax.random.randint(k_branch, (), 0, 4), 2 * jax.random.randint(k_val, (), 0, 2)
    )
    return jnp.where(jax.random.uniform(k_wrong) < config.p_wrong_key, wrong, action)
