"""The River environment: spline geometry, exact rules, a rasterized world and a pure-JAX camera.

`synjax.make("River-v0")`, `"River-heldout-v0"` and `"River-file-v0"` (`river_path=`, our JSON
format or a Unity export) are built here, cached per river file and world settings. The ids,
their keywords, the rules and each bad input's error: docs/environments.md, "River-v0".
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

from synjax.envs.river import geometry
from synjax.envs.river.bank import RiverBankEnv, make_river_bank
from synjax.envs.river.env import MAX_IMG_SIDE, EnvParams, EnvState, RiverEnv, river_params
from synjax.envs.river.follower import follower_action
from synjax.envs.river.render import render_topdown, write_episode_media
from synjax.envs.river.world import check_world_size

__all__ = [
    "MAX_IMG_SIDE",
    "EnvParams",
    "EnvState",
    "RiverBankEnv",
    "RiverEnv",
    "bank_size",
    "follower_action",
    "frame_fn",
    "frame_is_obs",
    "geometry",
    "make_river",
    "make_river_bank",
    "make_river_file",
    "render_topdown",
    "start_on_river",
    "write_episode_media",
]


@functools.lru_cache(maxsize=16)
def _cached_river(river: str, stamp, segment_length, bridges_json) -> geometry.River:
    bridges = None if bridges_json is None else json.loads(bridges_json)
    return geometry.load_river(river, segment_length=segment_length, bridges=bridges)


@functools.lru_cache(maxsize=16)
def _cached_env(
    river: str, stamp, segment_length, bridges_json, world_res, world_seed, camera
) -> RiverEnv:
    r = _cached_river(river, stamp, segment_length, bridges_json)
    return RiverEnv(r, world_res=world_res, world_seed=world_seed, camera=camera)


def _file_stamp(path: str) -> tuple[int, int, int] | None:
    """(mtime ns, size, inode) of a river file, so that the caches see a file edited in place
    (the river, and its env's name, follow the file's content); None if it cannot be read."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size, st.st_ino


def make_river(
    river: str = "default",
    river_path: str | Path | None = None,
    segment_length: float | None = None,
    bridges: list[dict] | None = None,
    world_res: float = 0.5,
    world_seed: int = 0,
    camera: str = "profiles",
    img_size: int | None = None,
    encoder_path: str | Path | None = None,
    **overrides: Any,
) -> tuple[RiverEnv, EnvParams]:
    """Build a River env (cached per river and world settings) and its params."""
    params = river_params(img_size, world_res, encoder_path, **overrides)
    source, stamp = river, None
    if river_path is not None or river not in geometry.BUILTIN_RIVERS:
        source = str(geometry.resolve_river_path(river if river_path is None else river_path))
        stamp = _file_stamp(source)
    bridges_json = None if bridges is None else json.dumps(bridges, sort_keys=True)
    if params.obs_mode == "rgb":  # the raster is built on first render: check its size first
        river_table = _cached_river(source, stamp, segment_length, bridges_json)
        check_world_size(river_table, float(world_res))
    env = _cached_env(
        source, stamp, segment_length, bridges_json, float(world_res), int(world_seed), camera
    )
    return env, params


def make_river_file(river_path: str | Path | None = None, **kwargs: Any):
    """`make_river(river_path=river_path, **kwargs)`, with river_path required (River-file-v0)."""
    if river_path is None:
        raise ValueError("River-file-v0 needs river_path='...json' (our format or a Unity export)")
    return make_river(river_path=river_path, **kwargs)


@functools.partial(jax.jit, static_argnames=("env",))
def _camera(env: RiverEnv | RiverBankEnv, state: EnvState, params: EnvParams) -> jax.Array:
    return env.render(state, params)


def frame_fn(env: Any, params: Any):
    """The registry's frame (`synjax.registry.EnvRow`): `state ->` the camera's uint8
    (img_height, img_width, 3) image of one state; None for a wrapped mode (`latent`) and a
    `state` bank (it builds no world)."""
    if not isinstance(env, RiverEnv | RiverBankEnv):
        return None
    bank = getattr(params, "bank", None)
    if bank is not None and bank.frame is None:
        return None  # a `state` bank: no world was built
    return lambda state: np.asarray(_camera(env, state, params))


def frame_is_obs(params: Any) -> bool:
    """Whether the camera's image is the observation (the rgb mode)."""
    return getattr(params, "obs_mode", None) == "rgb"


def bank_size(env: Any) -> int:
    """The registry's count of a bank's reset option (`synjax.registry.ResetOption`): its
    rivers (a wrapper's, `latent`, are its bank's)."""
    return int(env.n_rivers)


def start_on_river(env: Any, key: jax.Array, params: Any, river: jax.Array) -> Any:
    """The registry's start of a bank's reset option: `reset_state_to_river` (through a
    wrapper, `latent`, on its bank with its inner params)."""
    inner = getattr(env, "inner", None)
    if inner is not None:
        return start_on_river(inner, key, params.inner, river)
    return env.reset_state_to_river(key, params, river)
