"""The River environment: spline geometry, exact rules, a rasterized world and a pure-JAX camera.

`synjax.make("River-v0")`, `"River-heldout-v0"` and `"River-file-v0"` (`river_path=`, our JSON
format or a Unity export) are built here, cached per river file and world settings, and one
river of a bank alone (`make_bank_river`, the teleop's). The ids, their keywords, the rules and
each bad input's error: docs/environments.md, "River-v0".
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

from synjax.envs.river import generate, geometry
from synjax.envs.river.bank import (
    BANK_OPTIONS,
    RiverBankEnv,
    bank_range,
    generator_config,
    make_river_bank,
)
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
    "bank_river_count",
    "bank_size",
    "follower_action",
    "frame_fn",
    "frame_is_obs",
    "geometry",
    "make_bank_river",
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


def bank_river_count(
    n_rivers: int | None = None, river_seed: int | None = None, split: str = "train", **_: Any
) -> int:
    """The registry's count of a bank's rivers (`synjax.registry.TeleopRiver`): how many
    `make_river_bank(**options)` holds, read from its options (nothing is built)."""
    return bank_range(n_rivers, river_seed, split)[1]


@functools.lru_cache(maxsize=16)
def _generated_env(
    seed: int, config: generate.GeneratorConfig, world_res: float, world_seed: int, camera: str
) -> RiverEnv:
    return RiverEnv(
        generate.generate_river(seed, config),
        world_res=world_res,
        world_seed=world_seed,
        camera=camera,
    )


def make_bank_river(
    river: int,
    n_rivers: int | None = None,
    river_seed: int | None = None,
    split: str = "train",
    generator: generate.GeneratorConfig | dict | None = None,
    world_res: float = 0.5,
    world_seed: int = 0,
    camera: str = "profiles",
    img_size: int | None = None,
    cache_dir: Any = None,
    progress: Any = None,
    encoder_path: str | Path | None = None,
    **overrides: Any,
) -> tuple[RiverEnv, EnvParams]:
    """River `river` of the bank `make_river_bank(n_rivers=..., ...)` holds, alone, without
    building the bank: the generated river of seed `first seed + river` (the bank's generator)
    in a `RiverEnv` of the bank's world settings, and the bank's params less the bank; the
    bank steps that river bit for bit as this env does. `cache_dir` and `progress` (the bank's
    build's) are not used. A `river` not an int in 0 .. n_rivers - 1 is a ValueError naming
    it and the range. The registry's build of `TeleopRiver` (the teleop flies it)."""
    seed0, n = bank_range(n_rivers, river_seed, split)
    if isinstance(river, bool) or not isinstance(river, int | np.integer) or not 0 <= river < n:
        raise ValueError(
            f"river = {river!r}: expected an int in 0..{n - 1} (the bank's {n} rivers, seeds "
            f"{seed0} to {seed0 + n - 1})"
        )
    params = river_params(img_size, world_res, encoder_path, options=BANK_OPTIONS, **overrides)
    config = generator_config(generator)
    env = _generated_env(seed0 + int(river), config, float(world_res), int(world_seed), camera)
    if params.obs_mode == "rgb":  # the raster is built on first render: check its size first
        check_world_size(env.river, float(world_res))
    return env, params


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
