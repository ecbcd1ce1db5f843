"""Environment registry: `synjax.make(env_id)` for synjax envs, falling through to gymnax.

One explicit table (`SYNJAX_ENVS`) maps each synjax id to the function that builds it; the env
modules never import this one, so the layers point one way (the registry above the envs).

The table names modules rather than importing them, and this module imports nothing of JAX at
import time: importing gymnax (which every env module does) initialises the JAX backend, and
the CLI must choose the CPU device count, or start `jax.distributed`, before that
(`synjax.train`). This is the one place where that constraint is handled: an env module is
imported on the first `make` (or `known_ids`) that needs it.

An observation mode that is a wrapper around another one (`latent`: the camera's rgb image
through a frozen VAE encoder, `synjax.vision.latent`) is composed here too, so the envs do not
import the vision package.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

EnvFactory = Callable[..., tuple[Any, Any]]

# id -> (module, function, fixed keyword arguments): `function(**fixed, **kwargs)` builds it.
SYNJAX_ENVS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "CliffCircular-v0": ("synjax.envs.cliff_circular", "make_cliff_circular", {}),
    "River-v0": ("synjax.envs.river", "make_river", {}),
    "River-heldout-v0": ("synjax.envs.river", "make_river", {"river": "heldout"}),
    "River-file-v0": ("synjax.envs.river", "make_river_file", {}),
}
# obs_mode -> (module, function): `function(make_inner, encoder_path, **kwargs)` wraps the env
# that `make_inner` builds (the synjax envs whose observation modes include rgb).
OBS_WRAPPERS: dict[str, tuple[str, str]] = {"latent": ("synjax.vision.latent", "make_latent")}
_USER_ENVS: dict[str, EnvFactory] = {}  # register()


def register(env_id: str, factory: EnvFactory) -> None:
    """Register your own `factory(**kwargs) -> (env, env_params)` under `env_id`."""
    if env_id in SYNJAX_ENVS or env_id in _USER_ENVS:
        raise ValueError(f"environment id {env_id!r} is already registered")
    _USER_ENVS[env_id] = factory


def registered_ids() -> list[str]:
    """The synjax environment ids, and those given to `register` (gymnax's own ids are
    accepted by `make` too)."""
    return sorted([*SYNJAX_ENVS, *_USER_ENVS])


def known_ids() -> list[str]:
    """Every id `make` accepts: synjax's and gymnax's."""
    import gymnax

    return registered_ids() + list(gymnax.registered_envs)


def is_known(env_id: str) -> bool:
    return env_id in known_ids()


def _function(module: str, name: str) -> Callable[..., Any]:
    return getattr(importlib.import_module(module), name)


def make(env_id: str, **kwargs: Any) -> tuple[Any, Any]:
    """Build an environment and its default parameters.

    synjax ids take keyword overrides of their `EnvParams` fields (and any constructor
    options the env documents); any gymnax id is passed to `gymnax.make(env_id, **kwargs)`.

    Raises:
        ValueError: for an unknown id, listing the known ones, or an option the id fixes.
    """
    if env_id in _USER_ENVS:
        return _USER_ENVS[env_id](**kwargs)
    if env_id in SYNJAX_ENVS:
        module, name, fixed = SYNJAX_ENVS[env_id]
        clash = sorted(set(fixed) & set(kwargs))
        if clash:
            raise ValueError(f"{env_id} fixes {clash} (to {[fixed[k] for k in clash]}); use "
                             "River-v0 or River-file-v0 to choose them")  # fmt: skip
        build = _function(module, name)
        kwargs = {**fixed, **kwargs}
        wrapper = OBS_WRAPPERS.get(kwargs.get("obs_mode"))
        if wrapper is not None:
            return _function(*wrapper)(build, kwargs.pop("encoder_path", None), **kwargs)
        return build(**kwargs)
    import gymnax

    if env_id in gymnax.registered_envs:
        return gymnax.make(env_id, **kwargs)
    raise ValueError(
        f"unknown env id {env_id!r}; synjax ids: {', '.join(registered_ids())}; "
        f"gymnax ids: {', '.join(gymnax.registered_envs)}"
    )
