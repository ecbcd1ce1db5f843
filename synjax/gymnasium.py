"""Gymnasium 1.x adapters over the jitted synjax (and gymnax) environments: `make` gives one
`gymnasium.Env`, `make_vec` a `gymnasium.vector.VectorEnv` stepped in one jitted, vmapped call.
Importing the module registers every synjax id with Gymnasium as `synjax/<id>`.

Specification/details: docs/environments.md#through-gymnasium
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing
import os
import re
import sys
from collections.abc import Callable
from typing import Any

try:
    import gymnasium as gym
    from gymnasium import spaces as gym_spaces
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector.utils import batch_space
except ImportError as e:  # missing, or a 0.x Gymnasium without AutoresetMode
    raise ImportError(
        "synjax.gymnasium needs Gymnasium 1.x (gymnasium>=1.0,<2): pip install 'synjax[gymnasium]'"
    ) from e

import jax
import jax.numpy as jnp
import numpy as np
from jax._src import xla_bridge

import synjax
from synjax.envs.spaces import MultiDiscrete
from synjax.registry import env_row, resolve

__all__ = [
    "AUTORESET_MODES",
    "SynjaxEnv",
    "SynjaxVectorEnv",
    "make",
    "make_vec",
    "to_gymnasium_space",
]

MAX_SEED = 2**32  # seeds are 32-bit: jax.random.key keeps the low 32 bits of larger ones
RENDER_FPS = 10
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)  # the first: the default
GYMNASIUM_VERSION = tuple(int(part) for part in re.findall(r"\d+", gym.__version__)[:2])


# spaces and actions


def to_gymnasium_space(space: Any) -> gym_spaces.Space:
    """The Gymnasium space of a gymnax/synjax `Discrete`, `MultiDiscrete` or `Box`."""
    from gymnax.environments import spaces as gx

    if isinstance(space, gx.Discrete):
        return gym_spaces.Discrete(int(space.n))
    if isinstance(space, MultiDiscrete):
        return gym_spaces.MultiDiscrete(np.asarray(space.nvec, dtype=np.int64))
    if isinstance(space, gx.Box):
        dtype = np.dtype(space.dtype)
        shape = tuple(space.shape)
        low = np.broadcast_to(np.asarray(space.low, dtype=dtype), shape)
        high = np.broadcast_to(np.asarray(space.high, dtype=dtype), shape)
        return gym_spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    raise ValueError(
        f"the space {space!r} ({type(space).__name__}): the adapter supports Discrete, "
        "MultiDiscrete and Box"
    )


def _expected(space: gym_spaces.Space) -> str:
    """What an action of `space` is, in words."""
    if isinstance(space, gym_spaces.Discrete):
        return f"an integer in {int(space.start)}..{int(space.start + space.n - 1)}"
    if isinstance(space, gym_spaces.MultiDiscrete):
        return f"integers in 0..nvec-1 with nvec {space.nvec.tolist()}"
    return f"{space.dtype} values in [{space.low.min()}, {space.high.max()}] elementwise"


def _check_actions(actions: Any, space: gym_spaces.Space, num_envs: int | None) -> np.ndarray:
    """One action of `space` (`num_envs` None) or a batch (num_envs, *space.shape), checked, as
    int32 for discrete spaces, else the space's dtype."""
    a = np.asarray(actions)
    if num_envs is None:
        shape, name, given = space.shape, "action", f"action {actions!r} has"
        want = f"shape {shape}: {_expected(space)}"
    else:
        shape, name, given = (num_envs, *space.shape), "actions", "the actions have"
        want = f"shape {shape} (num_envs={num_envs}), each {_expected(space)}"
    if a.shape != shape:
        raise ValueError(f"{given} shape {a.shape}; expected {want}")
    discrete = isinstance(space, gym_spaces.Discrete | gym_spaces.MultiDiscrete)
    if a.dtype.kind not in ("iu" if discrete else "iuf"):
        raise ValueError(f"{given} dtype {a.dtype}; expected {want}")
    if isinstance(space, gym_spaces.Discrete):
        bad = (a < space.start) | (a >= space.start + space.n)
    elif isinstance(space, gym_spaces.MultiDiscrete):
        bad = (a < 0) | (a >= space.nvec)
    else:  # a Box (`to_gymnasium_space` makes no other)
        a = a.astype(space.dtype)
        bad = ~((a >= space.low) & (a <= space.high))
    if bad.any():
        if a.ndim:
            at = tuple(int(i) for i in np.argwhere(bad)[0])
            subject = f"{name}[{', '.join(map(str, at))}] = {a[at].item()!r}"
        else:
            subject = f"action {actions!r}"
        raise ValueError(
            f"{subject} is out of the action space {space}: expected {_expected(space)}"
        )
    return a.astype(np.int32) if discrete else a


def _fast_discrete(action: Any, space: gym_spaces.Space) -> np.ndarray | None:
    """An in-range int `action` of a `Discrete` space as int32 (without numpy's array
    machinery: the common case); else None."""
    if (
        isinstance(space, gym_spaces.Discrete)
        and isinstance(action, int | np.integer)
        and not isinstance(action, bool)
        and 0 <= int(action) - int(space.start) < int(space.n)  # Python ints: no overflow
    ):
        return np.array(action, np.int32)
    return None


def _check_seed(seed: Any) -> int | None:
    """`seed` as a Python int, after checking it is None or an integer in [0, MAX_SEED)."""
    if seed is None:
        return None
    if (
        isinstance(seed, bool | np.bool_)
        or not isinstance(seed, int | np.integer)
        or not (0 <= int(seed) < MAX_SEED)
    ):
        raise ValueError(f"seed {seed!r}: expected None or an int in [0, 2**32)")
    return int(seed)


def _key_bytes(seed: int | None) -> np.ndarray:
    """The raw bytes of `jax.random.key(seed)`, or of a key from OS entropy for None."""
    if seed is None:
        seed = int(np.random.default_rng().integers(MAX_SEED))
    return np.asarray(jax.random.key_data(jax.random.key(seed))).reshape(-1).view(np.uint8)


def _is_index(value: Any, count: int) -> bool:
    """Whether `value` is an int (not a bool) in 0..count-1."""
    return (
        isinstance(value, int | np.integer)
        and not isinstance(value, bool | np.bool_)
        and 0 <= int(value) < count
    )


def _reset_choices(
    options: dict[str, Any] | None,
    option: tuple[str, int] | None,
    num_envs: int | None,
    env_id: str,
) -> np.ndarray | None:
    """The starts that reset `options` choose, int32 (one, or `num_envs`), or None for none;
    `option` is the env's reset option `(name, count)` (None: it has none). A `ValueError` for
    any other options."""
    if not options:
        return None
    if option is None:
        raise ValueError(f"reset options {options!r}: {env_id} takes none (None or {{}})")
    name, count = option
    what = f"an int in 0..{count - 1}"
    if num_envs is not None:
        what += f", or a sequence of {num_envs} such ints (one per env)"
    if not isinstance(options, dict) or set(options) != {name}:
        raise ValueError(
            f"reset options {options!r} for {env_id}: expected None, {{}} or {{{name!r}: k}}, "
            f"k {what}"
        )
    value = options[name]
    shape = () if num_envs is None else (num_envs,)
    if _is_index(value, count):
        return np.full(shape, int(value), np.int32)
    if (
        num_envs is not None
        and isinstance(value, list | tuple | np.ndarray)
        and np.ndim(value) == 1
        and len(value) == num_envs
        and all(_is_index(v, count) for v in value)
    ):
        return np.array([int(v) for v in value], np.int32)
    raise ValueError(f"reset option {name}={value!r} for {env_id}: expected {what}")


def _check_autoreset_mode(mode: Any) -> AutoresetMode:
    """`mode` (an `AutoresetMode` or its value, e.g. "NextStep") as one of `AUTORESET_MODES`."""
    try:
        mode = AutoresetMode(mode)
    except (ValueError, TypeError):
        pass
    if mode not in AUTORESET_MODES:  # DISABLED (no auto-reset), or not a mode
        names = " or ".join(f"{m} ({m.value!r})" for m in AUTORESET_MODES)
        raise ValueError(f"autoreset_mode {mode!r}: expected {names} (the default: the first)")
    return mode


# processes: JAX does not survive fork()

_fork = {"jax_started": False, "in_child": False}  # at the last fork: JAX running, we the child


def _before_fork() -> None:
    _fork["jax_started"] = xla_bridge.backends_are_initialized()


def _after_fork_in_child() -> None:
    _fork["in_child"] = _fork["jax_started"]


os.register_at_fork(before=_before_fork, after_in_child=_after_fork_in_child)

_FORK_FIX = (
    "use gymnasium.vector.AsyncVectorEnv(..., context='spawn') (or 'forkserver'), or "
    "synjax.gymnasium.make_vec, which steps the whole batch in one process"
)


def _async_vector_context() -> str | None:
    """The start method of the `AsyncVectorEnv` being built on the stack above, if any."""
    frame = sys._getframe(2)
    init = gym.vector.AsyncVectorEnv.__init__.__code__
    while frame is not None:
        if frame.f_code is init:
            context = frame.f_locals["self"].context
            return multiprocessing.get_context(context).get_start_method()
        frame = frame.f_back
    return None


def _refuse_fork() -> None:
    """A `RuntimeError` where an env would run JAX in a forked process."""
    if _fork["in_child"]:
        raise RuntimeError(
            "synjax.gymnasium: this process was forked from one running JAX, whose runtime "
            f"does not survive fork() (it aborts in a mutex); {_FORK_FIX}"
        )
    if _async_vector_context() == "fork":
        raise RuntimeError(
            "synjax.gymnasium: AsyncVectorEnv with the 'fork' context would run JAX in forked "
            f"processes, whose runtime does not survive fork() (it aborts in a mutex); {_FORK_FIX}"
        )


# host arrays: pytrees as the bytes of one array


def _pad4(n: int) -> int:
    return -(-n // 4) * 4


@dataclasses.dataclass(frozen=True)
class _Codec:
    """A pytree of fixed-shape arrays as one uint8 array: the leaves' bytes in flattening order,
    each padded to a multiple of 4 (aligned for a view of its dtype); bools one byte each."""

    treedef: Any
    shapes: tuple[tuple[int, ...], ...]
    dtypes: tuple[np.dtype, ...]

    @classmethod
    def of(cls, tree: Any) -> _Codec:
        """The codec of a pytree of arrays or `jax.ShapeDtypeStruct`s."""
        leaves, treedef = jax.tree.flatten(tree)
        shapes = tuple(tuple(x.shape) for x in leaves)
        return cls(treedef, shapes, tuple(np.dtype(x.dtype) for x in leaves))

    @functools.cached_property
    def spans(self) -> tuple[tuple[int, int], ...]:
        """(offset, byte count) of each leaf."""
        out, offset = [], 0
        for shape, dtype in zip(self.shapes, self.dtypes, strict=True):
            n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
            out.append((offset, n))
            offset += _pad4(n)
        return tuple(out)

    @functools.cached_property
    def nbytes(self) -> int:
        return sum(_pad4(n) for _, n in self.spans)

    def pack(self, tree: Any) -> jax.Array:
        """(traced) The bytes of `tree`, uint8 (nbytes,)."""
        parts = []
        for x in self.treedef.flatten_up_to(tree):
            x = jnp.asarray(x)
            b = (
                x.astype(jnp.uint8)
                if x.dtype == jnp.bool_
                else jax.lax.bitcast_convert_type(x, jnp.uint8)
            )
            b = b.reshape(-1)
            parts += [b, jnp.zeros(_pad4(b.size) - b.size, jnp.uint8)]
        return jnp.concatenate(parts) if parts else jnp.zeros(0, jnp.uint8)

    def unpack(self, buf: jax.Array) -> Any:
        """(traced) The pytree whose bytes are `buf`."""
        leaves = []
        for shape, dtype, (offset, n) in zip(self.shapes, self.dtypes, self.spans, strict=True):
            b = buf[offset : offset + n]
            if dtype == np.bool_:
                x = b != 0
            elif dtype.itemsize == 1:
                x = jax.lax.bitcast_convert_type(b, dtype)
            else:
                x = jax.lax.bitcast_convert_type(b.reshape(-1, dtype.itemsize), dtype)
            leaves.append(x.reshape(shape))
        return self.treedef.unflatten(leaves)

    def unpack_host(self, buf: np.ndarray) -> Any:
        """The pytree whose bytes are the numpy array `buf`, as read-only views of it."""
        views = [
            buf[offset : offset + n].view(dtype).reshape(shape)
            for shape, dtype, (offset, n) in zip(self.shapes, self.dtypes, self.spans, strict=True)
        ]
        return self.treedef.unflatten(views)

    def pack_host(self, leaves: tuple[Any, ...]) -> list[np.ndarray]:
        """The bytes of the flat `leaves` (numpy values) as pieces to concatenate."""
        parts = []
        for x, dtype, (_, n) in zip(leaves, self.dtypes, self.spans, strict=True):
            parts.append(np.ascontiguousarray(x, dtype).reshape(-1).view(np.uint8))
            if _pad4(n) > n:
                parts.append(np.zeros(_pad4(n) - n, np.uint8))
        return parts


class _Program:
    """`program(env, params, key, states, *inputs) -> (key, states, outputs, side)` jitted as
    one call from one uint8 array (carry = key and states, then inputs) to one (next carry, then
    outputs); `side` stays on the device (SAME_STEP's final observations, fetched on demand)."""

    def __init__(
        self,
        program: Callable[..., Any],
        env: Any,
        params: Any,
        carry: _Codec,
        inputs: tuple[Any, ...],
    ):
        self.carry, self.inputs = carry, _Codec.of(inputs)
        key, states = carry.treedef.unflatten(
            [jax.ShapeDtypeStruct(s, d) for s, d in zip(carry.shapes, carry.dtypes, strict=True)]
        )
        key = jax.eval_shape(jax.random.wrap_key_data, key)
        shapes = jax.eval_shape(functools.partial(program, env), params, key, states, *inputs)
        self.outputs = _Codec.of(shapes[2])
        leaves, treedef = jax.tree.flatten(params)
        self._call = _compiled(program, env, treedef, carry, self.inputs, self.outputs)
        self.params = tuple(jax.device_put(leaves))  # flattened once: a step flattens a tuple

    def __call__(self, carry: np.ndarray, *inputs: Any) -> tuple[np.ndarray, Any, Any]:
        """(next carry, outputs as read-only numpy views, side) from `carry` and `inputs`."""
        buf = np.concatenate([carry, *self.inputs.pack_host(inputs)])
        packed, side = self._call(self.params, buf)
        out = np.asarray(packed)
        n = self.carry.nbytes
        return out[:n], self.outputs.unpack_host(out[n:]), side


@functools.lru_cache(maxsize=64)
def _compiled(
    program: Callable[..., Any],
    env: Any,
    params_def: Any,
    carry: _Codec,
    inputs: _Codec,
    outputs: _Codec,
) -> Callable[..., Any]:
    """The jitted `(params' leaves, bytes) -> (bytes, side)` of `program` for `env`, shared by
    every adapter of that env: one compile per env, program and shapes."""

    def run(param_leaves, buf):
        params = params_def.unflatten(param_leaves)
        key_data, states = carry.unpack(buf[: carry.nbytes])
        args = inputs.unpack(buf[carry.nbytes :])
        key = jax.random.wrap_key_data(key_data)
        key, states, out, side = program(env, params, key, states, *args)
        head = carry.pack((jax.random.key_data(key), states))
        return jnp.concatenate([head, outputs.pack(out)]), side

    return jax.jit(run)


# environments and their programs


def _build(env_id: str, env_kwargs: dict[str, Any]) -> tuple[Any, Any]:
    """`synjax.make(env_id, **env_kwargs)`, cached for hashable arguments so that adapters of
    one env share its compiled programs (cached per env object)."""
    try:
        key = (env_id, tuple(sorted(env_kwargs.items())))
        hash(key)
    except TypeError:  # e.g. River's `bridges`, a list of dicts
        return synjax.make(env_id, **env_kwargs)
    return _build_cached(key)


@functools.lru_cache(maxsize=32)
def _build_cached(key: tuple[str, tuple[tuple[str, Any], ...]]) -> tuple[Any, Any]:
    """`synjax.make` of `(env_id, sorted keyword items)`, kept for the next adapter."""
    env_id, items = key
    return synjax.make(env_id, **dict(items))


def _is_lazy(env: Any) -> bool:
    """Whether the env is a `StateObsEnv` (rules and observation apart, e.g. River)."""
    return all(hasattr(env, m) for m in ("transition", "reset_state", "get_obs"))


def _select(done: jax.Array, on_done: Any, otherwise: Any) -> Any:
    """Per env (leading axis), the leaves of `on_done` where `done`, else `otherwise`'s."""

    def pick(a, b):
        return jnp.where(done.reshape(done.shape + (1,) * (b.ndim - 1)), a, b)

    return jax.tree.map(pick, on_done, otherwise)


@functools.lru_cache(maxsize=16)
def _with_start(program: Callable[..., Any], start: Callable[..., Any] | None):
    """`program` whose resets take the reset option's starts from `start` (one object per
    pair, so that adapters of one env share its compile)."""
    return program if start is None else functools.partial(program, start=start)


def _lazy_start(env: Any, params: Any, key: jax.Array, choice: jax.Array, start: Any) -> Any:
    """A lazy env's start state: `reset_state`, or where `choice` >= 0 the reset option's
    start `choice` (`start`: `synjax.registry.ResetOption.start`)."""
    if start is None:
        return env.reset_state(key, params)
    return jax.lax.cond(
        choice >= 0,
        lambda: start(env, key, params, choice),
        lambda: env.reset_state(key, params),
    )


def _reset_one(env: Any, params: Any, key: jax.Array, state: Any):
    """`reset_env` of one env (`state` unused): (key, state, observation, None)."""
    key, sub = jax.random.split(key)
    obs, state = env.reset_env(sub, params)
    return key, state, obs, None


def _step_one(
    env: Any,
    params: Any,
    key: jax.Array,
    state: Any,
    action: jax.Array,
    reset: jax.Array,
    choice: jax.Array,
    start: Any = None,
):
    """`step_env` and the time limit, no auto-reset: (key, state, (obs, reward, terminated,
    truncated, info), None). For lazy envs (River) `reset` makes it a reset (on the start
    `choice` >= 0 picks, `_lazy_start`), so the camera compiles once; others reset by
    `_reset_one` (a `lax.cond` reset slows their steps)."""
    key, sub = jax.random.split(key)
    if _is_lazy(env):
        st, reward, terminated, info = env.transition(sub, state, action, params)
        state = jax.lax.cond(
            reset, lambda: _lazy_start(env, params, sub, choice, start), lambda: st
        )
        obs = env.get_obs(state, params)
    else:
        obs, state, reward, terminated, info = env.step_env(sub, state, action, params)
    truncated = env.is_truncated(state, params)
    return key, state, (obs, reward, terminated, truncated, info), None


def _observe_twice(env: Any, params: Any, kept: Any, ended: Any, any_ended: jax.Array):
    """(observations of `kept`, of `ended` or zeros when not `any_ended`), batched: one vmapped
    `get_obs` run once or twice in a loop, so that it (a camera render) is compiled once."""
    each = jax.vmap(env.get_obs, in_axes=(0, None))
    shape = jax.eval_shape(each, kept, params)

    def body(k, out):
        states = jax.tree.map(lambda a, b: jnp.where(k == 0, a, b), kept, ended)
        return out.at[k].set(each(states, params))

    out = jnp.zeros((2, *shape.shape), shape.dtype)
    out = jax.lax.fori_loop(0, 1 + any_ended.astype(jnp.int32), body, out)
    return out[0], out[1]


def _batch_transition(env: Any, params: Any, key: jax.Array, states: Any, actions: jax.Array):
    """Every env's step (per env a step key and a reset key split from one, as in gymnax):
    (key, reset keys, states, observations or None for lazy envs, reward, terminated,
    truncated, info)."""
    key, sub = jax.random.split(key)
    pairs = jax.vmap(jax.random.split)(jax.random.split(sub, actions.shape[0]))  # (n, 2) keys
    k_step, k_reset = pairs[:, 0], pairs[:, 1]
    batch = functools.partial(jax.vmap, in_axes=(0, 0, 0, None))
    if _is_lazy(env):
        st, reward, terminated, info = batch(env.transition)(k_step, states, actions, params)
        obs = None
    else:
        obs, st, reward, terminated, info = batch(env.step_env)(k_step, states, actions, params)
    truncated = jax.vmap(env.is_truncated, in_axes=(0, None))(st, params)
    return key, k_reset, st, obs, reward, terminated, truncated, info


def _batch_reset(
    env: Any, params: Any, keys: jax.Array, lazy: bool, choices: jax.Array, start: Any
) -> tuple[Any, Any]:
    """(states, observations or None for lazy envs) of a reset of every env (lazy ones on the
    starts `choices` >= 0 pick, `_lazy_start`)."""
    if lazy:
        one = functools.partial(_lazy_start, env, params, start=start)
        return jax.vmap(one)(keys, choices), None
    obs, states = jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)
    return states, obs


def _step_same(
    env: Any,
    params: Any,
    key: jax.Array,
    states: Any,
    actions: jax.Array,
    reset_all: jax.Array,
    choices: jax.Array,
    start: Any = None,
):
    """One SAME_STEP step of the batch, resetting the envs whose episode ended: (key, states,
    outputs, final observations). `reset_all` resets every env instead (on the starts
    `choices` >= 0 pick), so that `reset` runs this same program (one compile per env and
    batch size)."""
    lazy = _is_lazy(env)
    key, k_reset, st, final_obs, reward, terminated, truncated, info = _batch_transition(
        env, params, key, states, actions
    )
    done = terminated | truncated | reset_all
    fresh, fresh_obs = _batch_reset(env, params, k_reset, lazy, choices, start)
    next_states = _select(done, fresh, st)
    if lazy:
        obs, final_obs = _observe_twice(env, params, next_states, st, done.any() & ~reset_all)
    else:
        obs = _select(done, fresh_obs, final_obs)
    return key, next_states, (obs, reward, terminated, truncated, info), final_obs


def _step_next(
    env: Any,
    params: Any,
    key: jax.Array,
    states: Any,
    actions: jax.Array,
    resets: jax.Array,
    choices: jax.Array,
    start: Any = None,
):
    """One NEXT_STEP step of the batch: the envs in `resets` (bool (n,)) are reset (on the
    starts `choices` >= 0 pick) with reward 0, flags False and info zeroed, the others step:
    (key, states, outputs, None)."""
    lazy = _is_lazy(env)
    key, k_reset, st, obs, reward, terminated, truncated, info = _batch_transition(
        env, params, key, states, actions
    )
    fresh, fresh_obs = _batch_reset(env, params, k_reset, lazy, choices, start)
    next_states = _select(resets, fresh, st)
    if lazy:
        obs = jax.vmap(env.get_obs, in_axes=(0, None))(next_states, params)
    else:
        obs = _select(resets, fresh_obs, obs)
    stepped = (reward, terminated, truncated, info)
    reward, terminated, truncated, info = _select(
        resets, jax.tree.map(jnp.zeros_like, stepped), stepped
    )
    return key, next_states, (obs, reward, terminated, truncated, info), None


class _Runner:
    """An env's key and states as host bytes (the carry), stepped and reset by its programs:
    one env (`num_envs` None) or a batch (`_step_next` or `_step_same` by `mode`); `start` the
    reset option's (`synjax.registry.ResetOption.start`) or None."""

    def __init__(
        self,
        env: Any,
        params: Any,
        action_space: gym_spaces.Space,
        num_envs: int | None,
        mode: AutoresetMode | None,
        start: Callable[..., Any] | None = None,
    ):
        if start is not None and not _is_lazy(env):
            raise ValueError(
                f"{env.name}: a reset option (EnvRow.reset_option) needs a StateObsEnv "
                "(transition, reset_state, get_obs)"
            )
        self.num_envs = num_envs
        reset, keys = env.reset_env, jax.random.key(0)
        if num_envs is not None:
            reset = jax.vmap(reset, in_axes=(0, None))
            keys = jax.random.split(keys, num_envs)
        states = jax.eval_shape(reset, keys, params)[1]
        key_data = jax.eval_shape(jax.random.key_data, jax.random.key(0))
        self.codec = _Codec.of((key_data, states))
        self._key_nbytes = self.codec.spans[0][1]
        self.carry = np.zeros(self.codec.nbytes, np.uint8)  # zero states: a reset starts there
        self.carry[: self._key_nbytes] = _key_bytes(None)
        self.started = False  # no state before the first reset
        discrete = isinstance(action_space, gym_spaces.Discrete | gym_spaces.MultiDiscrete)
        batch = () if num_envs is None else (num_envs,)
        self.zero_actions = np.zeros(  # `_check_actions`'s dtype: the step's program
            (*batch, *action_space.shape), np.int32 if discrete else action_space.dtype
        )
        actions = jax.ShapeDtypeStruct(self.zero_actions.shape, self.zero_actions.dtype)
        flag_shape = (num_envs,) if mode is AutoresetMode.NEXT_STEP else ()  # per env, or one
        self.no_choices = np.full(batch, -1, np.int32)  # a reset's drawn starts
        program = {
            None: _step_one,
            AutoresetMode.NEXT_STEP: _step_next,
            AutoresetMode.SAME_STEP: _step_same,
        }[mode]
        inputs = (
            actions,
            jax.ShapeDtypeStruct(flag_shape, np.bool_),
            jax.ShapeDtypeStruct(batch, np.int32),
        )
        program = _with_start(program, start)
        self.step_program = _Program(program, env, params, self.codec, inputs)
        self.reset_program = (
            _Program(_reset_one, env, params, self.codec, ())
            if num_envs is None and not _is_lazy(env)
            else None
        )
        self.reset_flag = np.ones(flag_shape, np.bool_)

    def reset(self, seed: int | None, choices: np.ndarray | None = None) -> np.ndarray:
        """Reset (the key restarted from `seed` if given; on the reset option's starts
        `choices`, else drawn): the observation(s), read-only."""
        carry = self.carry
        if seed is not None:
            carry = carry.copy()
            carry[: self._key_nbytes] = _key_bytes(seed)
        if self.reset_program is not None:
            self.carry, obs, _ = self.reset_program(carry)
        else:
            choices = self.no_choices if choices is None else choices
            self.carry, (obs, *_), _ = self.step_program(
                carry, self.zero_actions, self.reset_flag, choices
            )
        self.started = True
        return obs

    def step(self, actions: np.ndarray, flag: np.ndarray) -> tuple[Any, Any]:
        """(outputs, side) of one step with checked `actions` and the program's flag(s)."""
        if not self.started:
            raise RuntimeError("step() before reset(): call reset() first")
        self.carry, out, side = self.step_program(self.carry, actions, flag, self.no_choices)
        return out, side

    @property
    def host_states(self) -> Any:
        """The gymnax state(s) as read-only numpy views of the carry."""
        return self.codec.unpack_host(self.carry)[1]

    @property
    def states(self) -> Any:
        """The gymnax state(s) as JAX arrays (None before the first reset)."""
        return jax.tree.map(jnp.asarray, self.host_states) if self.started else None


def _frame_fns(env_id: str, env: Any, params: Any) -> tuple[Callable[[Any], Any] | None, bool]:
    """(`state -> uint8 (H, W, 3)` for one state or None, whether that frame is the
    observation), from the env's registry row."""
    row = env_row(env_id)
    frame = None if row.frame is None else resolve(row.frame)(env, params)
    is_obs = frame is not None and row.frame_is_obs is not None
    return frame, is_obs and bool(resolve(row.frame_is_obs)(params))


def _render_modes(env_id: str, frame: Any, render_mode: str | None) -> list[str]:
    """The render modes an env offers; a `ValueError` when `render_mode` is not one of them."""
    modes = [] if frame is None else ["rgb_array"]
    if render_mode is not None and render_mode not in modes:
        why = (
            f"or one of {modes}"
            if modes
            else "(it has no frame to render with these options: its registry row's frame "
            "gives none, e.g. a bank of rivers in state mode, which builds no world)"
        )
        raise ValueError(f"render_mode {render_mode!r} for {env_id}: expected None {why}")
    return modes


def _env_at(states: Any, i: int) -> Any:
    """Env `i`'s state of a batched state."""
    return jax.tree.map(lambda x: x[i], states)


class _CliffOnHost:
    """CliffCircular's `step_env` and time limit in plain Python from the env module's tables
    (a JAX call's dispatch would be most of the cost of a step this small). The state is Python
    ints, the visited cells a bit mask; resets stay jitted. Tested against `step_env`."""

    def __init__(self, params: Any):
        from synjax.envs import cliff_circular as cc

        self.grid, self.limit, self.n_track = cc.GRID, int(params.max_steps_in_episode), cc.N_TRACK
        self.lap = (1 << cc.N_TRACK) - 1
        self.deltas = cc.ACTION_DELTAS.tolist()
        self.cliff = cc._BASE_PADDED.tolist()  # per flat cell (and off the grid): a base cliff
        weights = 1 << np.arange(cc.N_TRACK, dtype=np.int64)
        self.credit = (cc.PROJECTION_FLAT * weights).sum(axis=1).tolist()  # per cell, a mask
        window = cc._window_index(params.obs_side)  # per cell, the flat cells of its window
        self.window = cc._window_base_cliffs(params.obs_side).astype(np.float32)
        self.slot = [{int(c): k for k, c in enumerate(row)} for row in window]  # cell -> index

    def start(self, state: Any) -> dict[str, Any]:
        """The host state of a gymnax `EnvState` of numpy values (a reset's)."""
        visited = np.flatnonzero(state.visited)
        return {
            "pos": [int(v) for v in state.pos],
            "extra": [int(v) for v in state.extra],
            "visited": sum(1 << int(i) for i in visited),
            "time": int(state.time),
        }

    def step(self, state: dict[str, Any], action: int):
        """(observation, reward, terminated, truncated, info) of one step; `state` is updated."""
        (row, col), (d_row, d_col) = state["pos"], self.deltas[action]
        row, col = min(max(row + d_row, 0), self.grid - 1), min(max(col + d_col, 0), self.grid - 1)
        cell, extra = row * self.grid + col, state["extra"]
        fell = self.cliff[cell] or cell in extra
        new = 0 if fell else self.credit[cell] & ~state["visited"]
        state["visited"] |= new
        state["pos"], state["time"] = [row, col], state["time"] + 1
        terminated = fell or state["visited"] == self.lap
        obs = self.window[cell].copy()
        slot = self.slot[cell]
        for c in extra:
            if c in slot:
                obs[slot[c]] = 1.0
        reward = -100.0 if fell else float(new.bit_count())
        info = {"discount": np.float32(0.0 if terminated else 1.0)}
        return obs, reward, terminated, state["time"] >= self.limit, info

    def env_state(self, template: Any, state: dict[str, Any]) -> Any:
        """`state` as a gymnax state of JAX arrays, of `template`'s type and dtypes."""
        visited = [(state["visited"] >> i) & 1 for i in range(self.n_track)]
        values = {**state, "visited": visited}
        dtypes = {name: np.asarray(getattr(template, name)).dtype for name in values}
        return template.replace(**{k: jnp.asarray(v, dtypes[k]) for k, v in values.items()})


def _host_stepper(env: Any, params: Any) -> _CliffOnHost | None:
    """The host stepper of a single env, where there is one (CliffCircular)."""
    from synjax.envs.cliff_circular import CliffCircular

    return _CliffOnHost(params) if type(env) is CliffCircular else None


# Gymnasium's vector wrappers that, before 1.4, handle NEXT_STEP only (docs/environments.md#through-gymnasium).
_NEXT_STEP_ONLY = (
    (gym.vector.VectorObservationWrapper, gym.wrappers.vector.RecordEpisodeStatistics)
    if GYMNASIUM_VERSION < (1, 4)
    else ()
)


class _SameStepMetadata(dict):
    """A SAME_STEP vector env's metadata: `metadata["autoreset_mode"]` read by a wrapper of
    `_NEXT_STEP_ONLY` (a bare `assert` or wrong statistics otherwise) raises a `ValueError`."""

    def __getitem__(self, key: Any) -> Any:
        if key == "autoreset_mode":
            reader = sys._getframe(1).f_locals.get("self")
            if isinstance(reader, _NEXT_STEP_ONLY):
                raise ValueError(_same_step_refusal(type(reader)))
        return super().__getitem__(key)


def _same_step_refusal(wrapper: type) -> str:
    """Why `wrapper` cannot wrap a SAME_STEP env in this Gymnasium, and what to use."""
    if issubclass(wrapper, gym.wrappers.vector.RecordEpisodeStatistics):
        why = (
            "assumes NEXT_STEP: it would drop the first step of every episode after the first "
            "(fixed in Gymnasium 1.4)"
        )
    else:
        why = "accepts NEXT_STEP (or DISABLED) only: it would not transform infos['final_obs']"
    return (
        f"{wrapper.__name__} over make_vec(..., autoreset_mode=SAME_STEP): Gymnasium "
        f"{gym.__version__}'s {wrapper.__name__} {why}; use make_vec(..., "
        "autoreset_mode='NextStep'), the default"
    )


def _spec(env_id: str, kwargs: dict[str, Any], max_episode_steps: int | None) -> EnvSpec:
    """The spec Gymnasium needs to make this env again (`check_env` makes one per render mode)."""
    return EnvSpec(
        id=f"synjax/{env_id}",
        entry_point=make,
        vector_entry_point=make_vec,
        nondeterministic=False,
        max_episode_steps=max_episode_steps,
        order_enforce=False,
        disable_env_checker=True,
        kwargs={"env_id": env_id, **kwargs},
    )


class _Adapter:
    """What both adapters share: env, params, spaces, render modes, spec, runner, `reset`."""

    def _setup(
        self,
        env_id: str,
        render_mode: str | None,
        env_kwargs: dict[str, Any],
        num_envs: int | None,
        mode: AutoresetMode | None,
    ):
        """Set the shared attributes; returns one env's (observation space, action space)."""
        _refuse_fork()
        self.env, self.env_params = _build(env_id, env_kwargs)
        self.env_id = env_id
        self._frame, self._frame_is_obs = _frame_fns(env_id, self.env, self.env_params)
        self.metadata = {
            "render_modes": _render_modes(env_id, self._frame, render_mode),
            "render_fps": RENDER_FPS,
        }
        self.render_mode = render_mode
        self.max_episode_steps = getattr(self.env_params, "max_steps_in_episode", None)
        kwargs = {"render_mode": render_mode, **env_kwargs}
        if mode is not None:
            kwargs["autoreset_mode"] = mode
        self.spec = _spec(env_id, kwargs, self.max_episode_steps)
        obs_space = to_gymnasium_space(self.env.observation_space(self.env_params))
        action_space = to_gymnasium_space(self.env.action_space(self.env_params))
        option = env_row(env_id).reset_option
        start = None if option is None else resolve(option.start)
        self._option = None if option is None else (option.name, resolve(option.count)(self.env))
        self._runner = _Runner(self.env, self.env_params, action_space, num_envs, mode, start)
        self._obs: np.ndarray | None = None  # the last observation(s) returned, read-only
        return obs_space, action_space

    @property
    def spec(self) -> EnvSpec | None:
        """The env's spec, whose `max_episode_steps` is the env's own time limit."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        # `gymnasium.make` sets the registered spec, whose `max_episode_steps` is None
        if spec is not None and spec.max_episode_steps is None:
            spec = dataclasses.replace(spec, max_episode_steps=self.max_episode_steps)
        self._spec = spec

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start new episodes: (observation(s), {}); `seed` restarts the key, `options` the
        env's reset option (`{"river": k}` on a bank of rivers)."""
        choices = _reset_choices(options, self._option, self._runner.num_envs, self.env_id)
        seed = _check_seed(seed)
        self._obs = self._runner.reset(seed, choices)
        super().reset(seed=seed)  # gymnasium's: seeds `np_random`
        return self._obs.copy(), {}


class SynjaxEnv(_Adapter, gym.Env):
    """One synjax/gymnax env as a `gymnasium.Env`, no auto-reset (`make`)."""

    def __init__(self, env_id: str, render_mode: str | None = None, **env_kwargs: Any):
        self.observation_space, self.action_space = self._setup(
            env_id, render_mode, env_kwargs, None, None
        )
        self._ended = True
        self._no_reset = np.False_
        self._host = _host_stepper(self.env, self.env_params)
        self._host_state: dict[str, Any] | None = None

    @property
    def state(self) -> Any:
        """The gymnax state of the current episode (None before the first reset)."""
        if self._host is None or self._host_state is None:
            return self._runner.states
        return self._host.env_state(self._runner.host_states, self._host_state)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: (observation, {}); `seed` restarts the key."""
        out = super().reset(seed=seed, options=options)
        self._ended = False
        if self._host is not None:
            self._host_state = self._host.start(self._runner.host_states)
        return out

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """(observation, reward, terminated, truncated, info) of `step_env` and the time limit."""
        if self._ended:
            raise RuntimeError(
                "step() before reset() or after the episode ended (terminated or truncated): "
                "call reset() first"
            )
        a = _fast_discrete(action, self.action_space)
        if a is None:
            a = _check_actions(action, self.action_space, None)
        if self._host is not None:
            obs, reward, terminated, truncated, info = self._host.step(self._host_state, int(a))
            self._ended = terminated or truncated
            self._obs = obs  # a new array each step
            return obs, reward, terminated, truncated, info
        (obs, reward, terminated, truncated, info), _ = self._runner.step(a, self._no_reset)
        terminated, truncated = bool(terminated), bool(truncated)
        self._ended = terminated or truncated
        self._obs = obs
        info = {k: np.array(v)[()] for k, v in info.items()}  # 0-d arrays as numpy scalars
        return obs.copy(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame, uint8 (H, W, 3), when `render_mode="rgb_array"`; else None."""
        if self.render_mode is None or self._obs is None:
            return None
        return self._obs.copy() if self._frame_is_obs else self._frame(self.state)


class SynjaxVectorEnv(_Adapter, gym.vector.VectorEnv):
    """`num_envs` copies of a synjax/gymnax env as one `gymnasium.vector.VectorEnv` stepped by
    one jitted, vmapped call (`make_vec`)."""

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AUTORESET_MODES[0],
        **env_kwargs: Any,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs {num_envs!r}: expected an int >= 1")
        self.num_envs = int(num_envs)
        self.autoreset_mode = _check_autoreset_mode(autoreset_mode)
        obs_space, action_space = self._setup(
            env_id, render_mode, env_kwargs, self.num_envs, self.autoreset_mode
        )
        self.metadata["autoreset_mode"] = self.autoreset_mode
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            self.metadata = _SameStepMetadata(self.metadata)
        self.single_observation_space, self.single_action_space = obs_space, action_space
        self.observation_space = batch_space(obs_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)
        self._pending = np.zeros(self.num_envs, np.bool_)  # NEXT_STEP: reset at the next step
        self._no_reset = np.False_  # SAME_STEP's flag for a step

    @property
    def states(self) -> Any:
        """The batched gymnax state (leading axis num_envs; None before the first reset)."""
        return self._runner.states

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every env: (observations, {}); `seed` restarts the key."""
        out = super().reset(seed=seed, options=options)
        self._pending = np.zeros(self.num_envs, np.bool_)
        return out

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """(observations, rewards, terminations, truncations, infos) of one auto-resetting step;
        `actions` (num_envs, ...)."""
        actions = _check_actions(actions, self.single_action_space, self.num_envs)
        same = self.autoreset_mode is AutoresetMode.SAME_STEP
        flag = self._no_reset if same else self._pending
        (obs, reward, terminated, truncated, info), final_obs = self._runner.step(actions, flag)
        terminated, truncated = terminated.copy(), truncated.copy()
        done = terminated | truncated
        fresh = done if same else flag  # the envs whose top-level info is not this step's
        infos: dict[str, Any] = {}
        for k, v in info.items():
            infos[k], infos[f"_{k}"] = v.copy(), ~fresh
        if same and done.any():
            final = np.array(final_obs)
            boxed = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                boxed[i] = final[i]  # views of this step's own copy
            final_info: dict[str, Any] = {}
            for k, v in info.items():
                final_info[k], final_info[f"_{k}"] = v.copy(), done.copy()
            infos.update(
                final_obs=boxed,
                _final_obs=done.copy(),
                final_info=final_info,
                _final_info=done.copy(),
            )
        if not same:
            self._pending = done.copy()
        self._obs = obs
        return obs.copy(), reward.copy(), terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every env's current frame, uint8 (H, W, 3), when `render_mode="rgb_array"`."""
        if self.render_mode is None or self._obs is None:
            return None
        if self._frame_is_obs:
            return tuple(self._obs.copy())
        return tuple(self._frame(_env_at(self.states, i)) for i in range(self.num_envs))


def make(env_id: str, render_mode: str | None = None, **env_kwargs: Any) -> SynjaxEnv:
    """One env as a `gymnasium.Env` (no auto-reset); `env_kwargs` go to `synjax.make`,
    `render_mode` is None or "rgb_array". The env to give Stable-Baselines3, which takes no
    `gymnasium.vector.VectorEnv`. A `RuntimeError` in a process forked from one running JAX."""
    return SynjaxEnv(env_id, render_mode=render_mode, **env_kwargs)


def make_vec(
    env_id: str,
    num_envs: int,
    render_mode: str | None = None,
    autoreset_mode: AutoresetMode | str = AUTORESET_MODES[0],
    **env_kwargs: Any,
) -> SynjaxVectorEnv:
    """`num_envs` (>= 1) envs as one `gymnasium.vector.VectorEnv`, one jitted call per step;
    `autoreset_mode` NEXT_STEP (the default) or SAME_STEP; `env_kwargs` as for `make`. For
    Gymnasium-vector and CleanRL-style loops, not Stable-Baselines3 (give it `make`'s env)."""
    return SynjaxVectorEnv(
        env_id, num_envs, render_mode=render_mode, autoreset_mode=autoreset_mode, **env_kwargs
    )


def _register() -> None:
    """Register every synjax id with Gymnasium as `synjax/<id>` (once), time limit None."""
    for env_id in synjax.registered_ids():
        name = f"synjax/{env_id}"
        if name not in gym.registry:
            gym.register(
                id=name,
                entry_point=make,
                vector_entry_point=make_vec,
                kwargs={"env_id": env_id},
                disable_env_checker=True,
                order_enforce=False,
            )


_register()
