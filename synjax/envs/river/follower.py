"""A scripted centreline follower: a pure-JAX policy from the true state (jit- and vmap-able).

It flies the way it faces, steers at a point ahead on the centreline, and passes bridges under
or over the deck; its rules: docs/environments.md, River-v0 ("The scripted follower").
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from synjax.envs.river.env import FOLLOWER_LOOKAHEAD_M, SEAM_WINDOW, EnvState, RiverEnv, wrap_deg
from synjax.envs.river.env import SHORT_SEGMENT_M as SHORT_SEGMENT_M
from synjax.envs.river.geometry import BOX_DECK

LOOKAHEAD_M = FOLLOWER_LOOKAHEAD_M  # the look-ahead and seam facts live in the river's tables

TURN_DEADBAND_DEG = 5.0
TURN_IN_PLACE_DEG = 40.0
LATERAL_DEADBAND = 0.15  # of the width
ALT_DEADBAND = 0.5
BRIDGE_CLEARANCE_M = 6.0
CAREFUL_OFFSET_DEG = 30.0
CAREFUL_LATERAL_M = 0.25


def needs_care(env: RiverEnv) -> bool | jax.Array:
    """Whether the river has segments shorter than `SHORT_SEGMENT_M` (1.5 m) within
    `SEAM_WINDOW` points of its seam (a static fact of one river; traced for a bank's)."""
    return env._needs_care


def decks(env: RiverEnv):
    """`(box, is_deck)` for the bridge decks the policies steer around: one river's decks
    (is_deck True), or every box slot of a bank's river with its traced flag."""
    boxes = env._boxes
    if isinstance(boxes, np.ndarray):
        return [(box, True) for box in boxes[boxes[:, 9] == BOX_DECK]]
    return [(boxes[k], boxes[k, 9] == BOX_DECK) for k in range(boxes.shape[0])]


def with_care(care: bool | jax.Array, careful, action: jax.Array) -> jax.Array:
    """`careful()` where `care` holds: a static flag picks in Python, a bank's traced one by a
    select."""
    if care is False:
        return action
    return careful() if care is True else jnp.where(care, careful(), action)


def follower_action(
    env: RiverEnv, state: EnvState, target_alt: float | jax.Array = 4.0, params: Any = None
) -> jax.Array:
    """The follower's MultiDiscrete action (int32 (4,)) for one (unbatched) state of `env` (a
    river bank's needs its `params`)."""
    env = env.river_env(state, params)
    p = jnp.asarray(env._p_xz[:-1])
    n_pts = env.n_segments
    d2 = jnp.sum((p - state.pos) ** 2, axis=-1)
    i = jnp.argmin(env.distinct(d2))
    t_yaw = jnp.asarray(env._t_yaw[:-1])
    downstream = jnp.cos(jnp.radians(state.yaw - t_yaw[i])) >= 0.0
    step = env._follow_step
    j = jnp.where(downstream, i + step, i - step) % n_pts
    to = p[j] - state.pos
    desired = jnp.degrees(jnp.arctan2(to[0], to[1]))
    err = wrap_deg(desired - state.yaw)
    yaw_a = jnp.where(err > TURN_DEADBAND_DEG, 2, jnp.where(err < -TURN_DEADBAND_DEG, 0, 1))
    # The yaw branch is applied before the forward one: judge the forward move on the new yaw.
    err_after = err - 10.0 * (yaw_a - 1)
    fwd_a = jnp.where(jnp.abs(err_after) < TURN_IN_PLACE_DEG, 0, 1)
    # Side-step toward the centreline when far off it.
    n = jnp.asarray(env._n_xz[:-1])[i]
    off = jnp.dot(state.pos - p[i], n)
    width = jnp.asarray(env._widths[:-1])[i]
    yaw_new = jnp.radians(state.yaw + 10.0 * (yaw_a - 1))
    right = jnp.stack([jnp.cos(yaw_new), -jnp.sin(yaw_new)])
    push = -off * jnp.dot(n, right)  # > 0: move right to get back
    far = jnp.abs(off) > LATERAL_DEADBAND * width
    side_a = jnp.where(far & (push > 0.25), 2, jnp.where(far & (push < -0.25), 0, 1))
    target = jnp.asarray(target_alt, jnp.float32)
    # Near a bridge deck: above its bottom, climb over it rather than descend into it.
    for box, is_deck in decks(env):
        d = state.pos - box[np.array([0, 2])]
        across = jnp.abs(jnp.dot(d, box[6:8]))
        along = jnp.abs(jnp.dot(d, jnp.stack([box[7], -box[6]])))
        near = (along < box[5] + BRIDGE_CLEARANCE_M) & (across < box[3] + 1.0) & is_deck
        bottom = box[1] - box[4] - env.y_water
        top = box[1] + box[4] - env.y_water
        target = jnp.where(
            near,
            jnp.where(
                state.alt > bottom - 1.0,
                jnp.maximum(target, top + 1.5),
                jnp.minimum(target, bottom - 1.5),
            ),
            target,
        )
    alt_a = jnp.where(
        state.alt < target - ALT_DEADBAND, 0, jnp.where(state.alt > target + ALT_DEADBAND, 2, 1)
    )
    action = jnp.stack([alt_a, yaw_a, fwd_a, side_a]).astype(jnp.int32)
    action = with_care(
        needs_care(env),
        lambda: _careful(env, state, action, i, n_pts, downstream, t_yaw, off, n),
        action,
    )
    return _safe(env, state, action)


def _safe(env: RiverEnv, state: EnvState, action: jax.Array) -> jax.Array:
    """The first of a few variants of `action` whose next pose is in the volume and clear.

    Variants: as is, without the side-step, with a turn either way, a side-step either way
    instead of the forward move, and a turn on the spot (never the idle action).
    (The polygon of a Unity export has a few-cm sliver at its seam, where `p_N` misses `p_0`.)
    """
    cands = jnp.stack(
        [
            action,
            action.at[3].set(1),
            action.at[1].set(2),
            action.at[1].set(0),
            action.at[2].set(1).at[3].set(0),
            action.at[2].set(1).at[3].set(2),
            jnp.stack([action[0], jnp.where(action[1] == 1, 2, action[1]), 1, 1]),
        ]
    )

    def ok(a):
        xz, alt, yaw = env.move(state, a)
        band = (alt > 1.0) & (alt < 15.0)
        idle = jnp.all(a == 1)
        return band & env.inside_polygon(xz) & ~env.bridge_hit(xz, alt, yaw) & ~idle

    good = jax.vmap(ok)(cands)
    k = jnp.where(jnp.any(good), jnp.argmax(good), 0)
    return cands[k]


def _careful(env, state, action, i, n_pts, downstream, t_yaw, off, n):
    """Near the seam: heading 30 degrees clockwise of the direction of travel; forward alone
    when near the centreline, else a side-step alone back toward it."""
    line = jnp.where(downstream, t_yaw[i], t_yaw[i] + 180.0)
    err_c = wrap_deg(line + CAREFUL_OFFSET_DEG - state.yaw)
    yaw_c = jnp.where(err_c > TURN_DEADBAND_DEG, 2, jnp.where(err_c < -TURN_DEADBAND_DEG, 0, 1))
    yaw_new_c = jnp.radians(state.yaw + 10.0 * (yaw_c - 1))
    right_c = jnp.stack([jnp.cos(yaw_new_c), -jnp.sin(yaw_new_c)])
    heading_c = jnp.stack([jnp.sin(yaw_new_c), jnp.cos(yaw_new_c)])
    # Side-step only when off-centre on the side the forward move drifts to (no limit cycle).
    drift = jnp.sign(jnp.dot(heading_c, n))
    correct = off * drift > CAREFUL_LATERAL_M
    side_c = jnp.where(correct, jnp.where(-off * jnp.dot(n, right_c) > 0, 2, 0), 1)
    fwd_c = jnp.where(correct, 1, 0)
    careful = (i <= SEAM_WINDOW) | (i >= n_pts - SEAM_WINDOW)
    careful_action = jnp.stack([action[0], yaw_c, fwd_c, side_c]).astype(jnp.int32)
    return jnp.where(careful, careful_action, action)


def follower_episodes(
    env: RiverEnv, params, keys: jax.Array, n_steps: int
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The follower's episodes from `env.reset(key)` for each of `keys (n, 2)`, up to `n_steps`
    steps each: `(return, steps, final event, visited segments)`, each `(n,)` (event 0: the
    episode was still running). One jitted, vmapped scan."""

    def episode(key):
        _, s = env.reset(key, params)

        def body(c, k):
            s, done, ret, steps, event = c
            action = follower_action(env, s, params=params)
            _, s2, r, term, info = env.step_env(k, s, action, params)
            ret = ret + jnp.where(done, 0.0, r)
            event = jnp.where(done, event, info["event"])
            return (s2, done | term, ret, steps + ~done, event), None

        init = (s, jnp.asarray(False), jnp.float32(0), jnp.int32(0), jnp.int32(0))
        (s, _, ret, steps, event), _ = jax.lax.scan(body, init, jax.random.split(key, n_steps))
        return ret, steps, event, jnp.sum(s.visited)

    return jax.jit(jax.vmap(episode))(keys)
