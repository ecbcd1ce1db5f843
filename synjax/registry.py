"""Environment registry: `synjax.make(env_id)` for synjax envs, falling through to gymnax.

One explicit table (`SYNJAX_ENVS`) maps each synjax id to its row (`EnvRow`): how to build it
and what the rest of synjax asks of it (scripted and human demonstrations, what a return means,
a frame to render, the teleop's kind and river, a reset option). Rows name modules instead of
importing them: env modules never import this one, and importing it starts no JAX backend (the
CLI chooses the CPU device count first). `register` adds a row of your own;
[docs/architecture.md](../docs/architecture.md) says how to add an env.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

EnvFactory = Callable[..., tuple[Any, Any]]
# A function, or the "module:function" that names it (imported when first used).
Ref = str | Callable[..., Any]


@dataclass(frozen=True)
class ResetOption:
    """A Gymnasium reset option `options={name: k}` (an int, 0 <= k < `count(env)`) that starts
    the episode on the env's k-th start: `start(env, key, params, k) -> state`, k traced."""

    name: str
    count: Ref
    start: Ref


@dataclass(frozen=True)
class TeleopRiver:
    """The one river the teleop flies of an env of several (a bank): `--river k`, k an int in
    0 .. `count(**options) - 1`, and `build(k, **options) -> (env, env_params)` that river
    alone (a one-river env: the page, its map and the recording are a river file's)."""

    count: Ref
    build: Ref


@dataclass(frozen=True)
class EnvRow:
    """What synjax knows of an env id. Functions are given directly or as "module:function".

    build: `build(**fixed, **kwargs) -> (env, env_params)`.
    demonstrator: `demonstrator(key, env, env_params, n_episodes) -> Demonstrations`, the
        scripted demonstrations a BC expert trains on by default (None: a file is needed).
    human_demonstrations: the file of shipped human demonstrations under synjax/data/files.
    full_return: a return that means a whole episode done well (a full lap).
    return_scale: what a return means, in words, for the lines a run ends with.
    frame: `frame(env, env_params) -> (state -> RGB uint8 image)`, to render (Gymnasium).
    frame_is_obs: `frame_is_obs(env_params) -> bool`, whether that image is the observation.
    teleop: the teleop's kind of page for it ("river", "cliff"; None: not supported).
    teleop_river: for an env of several rivers, the one the teleop flies (`TeleopRiver`).
    reset_option: a Gymnasium reset option (`ResetOption`; None: reset takes no options).
    """

    build: Ref
    fixed: dict[str, Any] = field(default_factory=dict)
    demonstrator: Ref | None = None
    human_demonstrations: str | None = None
    full_return: float | None = None
    return_scale: str | None = None
    frame: Ref | None = None
    frame_is_obs: Ref | None = None
    teleop: str | None = None
    teleop_river: TeleopRiver | None = None
    reset_option: ResetOption | None = None


_CLIFF = dict(
    demonstrator="synjax.data.cliff_demonstrator:demonstrations",
    full_return=20.0,
    return_scale="a return of 20 is a full lap, every track cell credited",
    frame="synjax.envs.cliff_circular:frame_fn",
    teleop="cliff",
)
_RIVER = dict(
    demonstrator="synjax.data.river_demonstrator:demonstrations",
    full_return=10.0,
    return_scale="a return of 10 is a full lap",
    frame="synjax.envs.river:frame_fn",
    frame_is_obs="synjax.envs.river:frame_is_obs",
    teleop="river",
)
SYNJAX_ENVS: dict[str, EnvRow] = {
    "CliffCircular-v0": EnvRow(
        "synjax.envs.cliff_circular:make_cliff_circular",
        human_demonstrations="cliff_human_demos.npz",
        **_CLIFF,
    ),
    "River-v0": EnvRow("synjax.envs.river:make_river", **_RIVER),
    "River-heldout-v0": EnvRow("synjax.envs.river:make_river", {"river": "heldout"}, **_RIVER),
    "River-file-v0": EnvRow("synjax.envs.river:make_river_file", **_RIVER),
    # A bank of generated rivers (docs/environments.md); the teleop flies one river alone.
    "River-procgen-v0": EnvRow(
        "synjax.envs.river.bank:make_river_bank",
        **_RIVER
        | {
            "teleop_river": TeleopRiver(
                "synjax.envs.river:bank_river_count", "synjax.envs.river:make_bank_river"
            ),
            "reset_option": ResetOption(
                "river", "synjax.envs.river:bank_size", "synjax.envs.river:start_on_river"
            ),
        },
    ),
}
# gymnax ids synjax has something to say of (any other gymnax id builds, with an empty row).
GYMNAX_ROWS: dict[str, EnvRow] = {
    "CartPole-v1": EnvRow("gymnax", return_scale="500 is the most an episode can return"),
}
# obs_mode -> (module, function): `function(make_inner, encoder_path, **kwargs)` wraps the env
# that `make_inner` builds (the synjax envs whose observation modes include rgb).
OBS_WRAPPERS: dict[str, tuple[str, str]] = {"latent": ("synjax.vision.latent", "make_latent")}
_USER_ENVS: dict[str, EnvRow] = {}  # register()


def register(env_id: str, factory: EnvFactory, **row: Any) -> None:
    """Register your own `factory(**kwargs) -> (env, env_params)` under `env_id`, with what
    else synjax may ask of it (`EnvRow`'s fields: `demonstrator`, `full_return`, ...)."""
    if env_id in SYNJAX_ENVS or env_id in _USER_ENVS:
        raise ValueError(f"environment id {env_id!r} is already registered")
    try:
        _USER_ENVS[env_id] = EnvRow(factory, **row)
    except TypeError as e:
        raise ValueError(f"register({env_id!r}): {e}; the fields are those of EnvRow") from None


def env_row(env_id: str) -> EnvRow:
    """The row of `env_id` (a gymnax id without one: an empty row)."""
    if env_id in _USER_ENVS:
        return _USER_ENVS[env_id]
    if env_id in SYNJAX_ENVS:
        return SYNJAX_ENVS[env_id]
    return GYMNAX_ROWS.get(env_id, EnvRow("gymnax"))


def resolve(ref: Ref) -> Callable[..., Any]:
    """The function `ref` is or names ("module:function")."""
    if callable(ref):
        return ref
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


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


def parse_env_options(items: Iterable[str], what: str = "env option") -> dict[str, Any]:
    """`KEY=VALUE` strings (a command line's) as `make` keywords: each VALUE read as JSON
    where it parses (`3`, `true`, `[1, 2]`), else kept as a string; `what` names an item in
    the error for one without `=`."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{what} {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def evaluation_params(env_params: Any) -> Any:
    """The env params an evaluation uses: the params' own `for_evaluation()` where they have
    one (River's: the canonical look, when training randomizes it), else the same params."""
    to_evaluation = getattr(env_params, "for_evaluation", None)
    return env_params if to_evaluation is None else to_evaluation()


def make(env_id: str, **kwargs: Any) -> tuple[Any, Any]:
    """Build an environment and its default parameters.

    synjax ids take keyword overrides of their `EnvParams` fields (and any constructor
    options the env documents); any gymnax id is passed to `gymnax.make(env_id, **kwargs)`.

    Raises:
        ValueError: for an unknown id, listing the known ones, or an option the id fixes.
    """
    if env_id in _USER_ENVS:
        return resolve(_USER_ENVS[env_id].build)(**kwargs)
    if env_id in SYNJAX_ENVS:
        row = SYNJAX_ENVS[env_id]
        clash = sorted(set(row.fixed) & set(kwargs))
        if clash:
            raise ValueError(
                f"{env_id} fixes {clash} (to {[row.fixed[k] for k in clash]}); use River-v0 "
                "or River-file-v0 to choose them"
            )
        build = resolve(row.build)
        kwargs = {**row.fixed, **kwargs}
        wrapper = OBS_WRAPPERS.get(kwargs.get("obs_mode"))
        if wrapper is not None:
            wrap = resolve(":".join(wrapper))
            return wrap(build, kwargs.pop("encoder_path", None), **kwargs)
        return build(**kwargs)
    import gymnax

    if env_id in gymnax.registered_envs:
        return gymnax.make(env_id, **kwargs)
    raise ValueError(
        f"unknown env id {env_id!r}; synjax ids: {', '.join(registered_ids())}; "
        f"gymnax ids: {', '.join(gymnax.registered_envs)}"
    )
