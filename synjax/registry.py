"""Environment registry: `synjax.make(env_id)` for synjax envs, falling through to gymnax."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

# gymnax is imported inside the functions below: importing it initialises the JAX backend, and
# the CLI must be able to choose the number of CPU devices first (see synjax.train).

EnvFactory = Callable[..., tuple[Any, Any]]
_REGISTRY: dict[str, EnvFactory] = {}


def register(env_id: str, factory: EnvFactory) -> None:
    """Register `factory(**kwargs) -> (env, env_params)` under `env_id`."""
    if env_id in _REGISTRY:
        raise ValueError(f"environment id {env_id!r} is already registered")
    _REGISTRY[env_id] = factory


def _load_envs() -> None:
    import synjax.envs  # noqa: F401  (registers the synjax environments)


def registered_ids() -> list[str]:
    """The synjax environment ids (gymnax's own ids are accepted by `make` too)."""
    _load_envs()
    return sorted(_REGISTRY)


def known_ids() -> list[str]:
    """Every id `make` accepts: synjax's and gymnax's."""
    import gymnax

    return registered_ids() + list(gymnax.registered_envs)


def is_known(env_id: str) -> bool:
    return env_id in known_ids()


def make(env_id: str, **kwargs: Any) -> tuple[Any, Any]:
    """Build an environment and its default parameters.

    synjax ids take keyword overrides of their `EnvParams` fields (and any constructor
    options the env documents); any gymnax id is passed to `gymnax.make(env_id, **kwargs)`.

    Raises:
        ValueError: for an unknown id, listing the known ones.
    """
    import gymnax

    _load_envs()
    if env_id in _REGISTRY:
        return _REGISTRY[env_id](**kwargs)
    if env_id in gymnax.registered_envs:
        return gymnax.make(env_id, **kwargs)
    raise ValueError(
        f"unknown env id {env_id!r}; synjax ids: {', '.join(registered_ids())}; "
        f"gymnax ids: {', '.join(gymnax.registered_envs)}"
    )
