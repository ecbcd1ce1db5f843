"""Gymnasium 1.x adapters over the jitted synjax (and gymnax) environments.

    from synjax.gymnasium import make, make_vec

    envs = make_vec("CliffCircular-v0", num_envs=64)              # a gymnasium.vector.VectorEnv
    obs, infos = envs.reset(seed=0)                               # float32 (64, 25)
    obs, rewards, terminations, truncations, infos = envs.step(envs.action_space.sample())
    env = make("River-v0", obs_mode="state", render_mode="rgb_array")   # a gymnasium.Env

`env_id` and `env_kwargs` are what `synjax.make` accepts (synjax ids with their `EnvParams`
overrides and options, e.g. River's `obs_mode="state"|"rgb"|"latent"`, `img_size`,
`river_path`; any gymnax id).

**Registered with Gymnasium** as `synjax/<id>` when this module is imported. Gymnasium 1.x
loads no plugins (its entry-point plugin loader was removed in 1.0), so a program that has not
imported it names the module in the id, Gymnasium's own way of loading an env's package:
`gymnasium.make("synjax.gymnasium:synjax/CliffCircular-v0")`, and
`gymnasium.make_vec("synjax.gymnasium:synjax/CliffCircular-v0", num_envs=8,
vectorization_mode="vector_entry_point")` builds `make_vec`'s class (its keyword arguments,
`autoreset_mode` too, go to `make_vec`; Gymnasium refuses `vector_kwargs` there). Every env's
`spec.max_episode_steps` is its own time limit (`max_steps_in_episode`: CliffCircular 128,
River 1000); the registered specs leave it None, because the env truncates itself and a
`TimeLimit` added by `gymnasium.make` at the default would cut short an env made with a longer
`max_steps_in_episode` (`gymnasium.make(..., max_episode_steps=n)` still adds one).

**Vector env** (`SynjaxVectorEnv`): the whole batch is one jitted, vmapped call per `step` (and
per `reset`, which runs the same compiled program); numpy arrays come out: observations of
`observation_space` (the single space batched, e.g. float32 (num_envs, 25)), rewards float32
(num_envs,), terminations and truncations bool (num_envs,) kept apart as gymnax 1.0 gives them
(both may be True), infos as Gymnasium batches them (each key an array over the envs, with a
bool mask `_key`).

**Autoreset** (`make_vec(..., autoreset_mode=...)`, an `AutoresetMode` or its value):

* `AutoresetMode.NEXT_STEP` (the default, as in Gymnasium's own vector envs): an env whose
  episode ends returns that episode's last observation; its next `step` ignores its action and
  resets it, returning the new episode's first observation with reward 0, both flags False
  and an info whose masks are False for it. Gymnasium's vector wrappers are written for this
  mode: those of Gymnasium < 1.4 (`RecordEpisodeStatistics`, `NormalizeReward`, the
  observation wrappers) assume it whatever the env says, so it is the mode whose episode
  statistics are right with every Gymnasium 1.x.
* `AutoresetMode.SAME_STEP`, the gymnax auto-reset itself: an env whose episode ends is reset
  within that step, so the observation returned for it is the first one of its next episode.
  The last observation of the ended episode is in `infos["final_obs"]` (an object array over
  the envs, holding the env's observation where `infos["_final_obs"]` is True and None
  elsewhere) and that step's info in `infos["final_info"]`, as `SyncVectorEnv` gives them in
  this mode; the top-level infos then belong to the new episode, so their masks are False for
  the envs just reset (the values are kept). The final observation is exactly the one
  `step_env` gives for that state and action (for envs with `transition`/`reset_state`/
  `get_obs`, such as River, the kept state is observed once and the ended states only on steps
  where an episode ended). No step is spent on resets. Under Gymnasium < 1.4, whose
  `RecordEpisodeStatistics` would drop the first step of every later episode and whose
  observation wrappers accept NEXT_STEP only, building either on a SAME_STEP env raises a
  `ValueError` saying so (instead of wrong statistics or a bare `AssertionError`);
  Gymnasium < 1.4's `NormalizeReward`, which reads no mode, would count wrongly: use NEXT_STEP.

Per env, a step's key is split into a step key and a reset key, as gymnax's `step` does.

**Single env** (`SynjaxEnv`): one env, no auto-reset (stepping an ended episode is an error):
`step_env` and the time limit, and `reset_env`, jitted (for River in one program); the reward a
Python float, the flags Python bools, the info's values numpy scalars.

**Host arrays in, host arrays out**: the key and the env state live on the host as the bytes
of one numpy array; a `step` is one jitted call taking one array (that state, the action) and
returning one array (the next state, the observation, reward, flags and info, each a view
read at a fixed offset), so the fixed cost of a step (dispatch and transfers) is that of one
small program with one input and one output (`docs/benchmarks.md`, "Through Gymnasium").
`SynjaxEnv.state` and `SynjaxVectorEnv.states` give the state as a gymnax state of JAX arrays.
The single CliffCircular env goes further: its step runs in plain Python on the host from the
env module's own tables (`_CliffOnHost`: no JAX call, as its rules draw no randomness; resets
stay jitted), checked step for step against `step_env` in the tests.

**Seeding**: `reset(seed=s)` (an int or numpy integer in [0, 2**32)) sets the JAX key to
`jax.random.key(s)`, so the same seed and the same actions give the same trajectory;
`reset()` without a seed continues from the internal key, which starts from OS entropy. The
keys of one `make_vec` batch are split from one key, so a seed gives different episodes to the
different envs. A bad seed or option is refused before anything is reset.

**Spaces**: gymnax `Discrete(n)` -> `gymnasium.spaces.Discrete(n)` (int64), synjax
`MultiDiscrete(nvec)` -> `MultiDiscrete(nvec)` (int64), `Box` -> `Box` with the env's bounds
and dtype (CliffCircular float32 [0, 1]; River rgb uint8 [0, 255], River state float32 with
finite bounds); other spaces (gymnax `Dict`, `Tuple`) are refused. Actions are checked against
the action space (shape, integer dtype, range) and rejected with an error naming the value and
what was expected.

**Rendering** (`render_mode="rgb_array"`): the frame of the env's registry row
(`synjax.registry.EnvRow.frame`, also for envs given to `synjax.register`): CliffCircular's
top-down grid picture (`render_rgb`, uint8 (192, 192, 3)) and River's camera frame (uint8
(img_height, img_width, 3): the observation itself in `rgb` mode); the vector env renders a
tuple of every env's frame.

**Processes**: JAX's runtime does not survive `fork()`, so an env is refused, with a
`RuntimeError` saying what to use, in a process forked from one where JAX had started, and an
`AsyncVectorEnv` whose context forks is refused when it builds its first env (in the calling
process): use `AsyncVectorEnv(..., context="spawn")` or `"forkserver"`, or `make_vec`, which
steps the whole batch in this process without copies of Python envs. Compiled programs can be
kept across processes with `synjax.runner.use_compilation_cache(path)`, called first.

Gymnasium is synjax's optional extra `synjax[gymnasium]` (gymnax 1.0 itself depends on it, so it
is usually there already); no other synjax module imports it.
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


# ---------------------------------------------------------------------------------------------
# spaces and actions


def to_gymnasium_space(space: Any) -> gym_spaces.Space:
    """The Gymnasium space of a gymnax or synjax `Discrete`, `MultiDiscrete` or `Box` (the
    adapter's observations and actions are single arrays); a `ValueError` names any other."""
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
    """`actions` as a numpy array for the env (int32 for discrete spaces, else the space's
    dtype): one action of `space` (`num_envs` None) or a batch (num_envs, *space.shape). A
    `ValueError` names the value and what was expected."""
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
    """`action` as int32 when it is a Python or numpy integer inside a `Discrete` space (the
    common case, checked without numpy's array machinery); else None (`_check_actions`)."""
    if (
        isinstance(space, gym_spaces.Discrete)
        and isinstance(action, int | np.integer)
        and not isinstance(action, bool)
        and 0 <= int(action) - int(space.start) < int(space.n)  # Python ints: no overflow
    ):
        return np.array(action, np.int32)
    return None


def _check_seed(seed: Any) -> int | None:
    """`seed` as a Python int (numpy integers accepted) after checking it is None or in
    [0, MAX_SEED); a `ValueError` otherwise, before anything is reset."""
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


def _check_options(options: dict[str, Any] | None) -> None:
    if options:
        raise ValueError(f"reset options {options!r}: the adapter takes none (None or {{}})")


def _check_autoreset_mode(mode: Any) -> AutoresetMode:
    """`mode` (an `AutoresetMode` or its value, e.g. "NextStep") as one of `AUTORESET_MODES`;
    else a `ValueError` naming it."""
    try:
        mode = AutoresetMode(mode)
    except (ValueError, TypeError):
        pass
    if mode not in AUTORESET_MODES:  # DISABLED (no auto-reset), or not a mode
        names = " or ".join(f"{m} ({m.value!r})" for m in AUTORESET_MODES)
        raise ValueError(f"autoreset_mode {mode!r}: expected {names} (the default: the first)")
    return mode


# ---------------------------------------------------------------------------------------------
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
    """A `RuntimeError` where an env would run JAX in a forked process (module docstring)."""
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


# ---------------------------------------------------------------------------------------------
# host arrays: pytrees as the bytes of one array


def _pad4(n: int) -> int:
    return -(-n // 4) * 4


@dataclasses.dataclass(frozen=True)
class _Codec:
    """How a pytree of arrays (fixed shapes and dtypes) travels as one uint8 array: each
    leaf's bytes in flattening order, padded to a multiple of 4 (so that every leaf is aligned
    for a view of its dtype); bools as one byte each."""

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
    """One jitted env program on host arrays: `program(env, params, key, states, *inputs) ->
    (key, states, outputs, side)` compiled as one call from one uint8 array (the carry, i.e.
    the key and states, then the inputs) to one uint8 array (the next carry, then the
    outputs), plus `side`, device arrays left on the device (None, or SAME_STEP's final
    observations, fetched only when an episode ended)."""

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
    """The jitted `(params' leaves, bytes) -> (bytes, side)` of `program` for `env` (`params_def`
    the params' treedef), shared by every adapter of that env (one compile per env, program
    and shapes)."""

    def run(param_leaves, buf):
        params = params_def.unflatten(param_leaves)
        key_data, states = carry.unpack(buf[: carry.nbytes])
        args = inputs.unpack(buf[carry.nbytes :])
        key = jax.random.wrap_key_data(key_data)
        key, states, out, side = program(env, params, key, states, *args)
        head = carry.pack((jax.random.key_data(key), states))
        return jnp.concatenate([head, outputs.pack(out)]), side

    return jax.jit(run)


# ---------------------------------------------------------------------------------------------
# environments and their programs


def _build(env_id: str, env_kwargs: dict[str, Any]) -> tuple[Any, Any]:
    """`synjax.make(env_id, **env_kwargs)`, the same objects again for the same hashable
    arguments, so that adapters of one env share compiled programs (they are cached per env
    object)."""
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


def _reset_one(env: Any, params: Any, key: jax.Array, state: Any):
    """`reset_env` of one env (`state` unused): (key, state, observation, None)."""
    key, sub = jax.random.split(key)
    obs, state = env.reset_env(sub, params)
    return key, state, obs, None


def _step_one(
    env: Any, params: Any, key: jax.Array, state: Any, action: jax.Array, reset: jax.Array
):
    """One step of one env: `step_env` from `state` with `action` and the time limit, no
    auto-reset: (key, state, (obs, reward, terminated, truncated, info), None).

    For envs that observe their state apart (`_is_lazy`, River), `reset` (a bool scalar) makes
    it a reset instead (then only the observation and state are meaningful), so that their
    observation (a camera render) is compiled once for both. Other envs ignore it and reset by
    `_reset_one`: their programs are cheap to compile, and the reset in a `lax.cond` makes each
    of their steps slower on CPU (docs/benchmarks.md, "Through Gymnasium").
    """
    key, sub = jax.random.split(key)
    if _is_lazy(env):
        st, reward, terminated, info = env.transition(sub, state, action, params)
        state = jax.lax.cond(reset, lambda: env.reset_state(sub, params), lambda: st)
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
    """Every env's step from `states` with `actions` (per env, a step key and a reset key split
    from one, as gymnax's `step` does): (key, reset keys, stepped states, step observations or
    None for lazy envs, reward, terminated, truncated, info)."""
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


def _batch_reset(env: Any, params: Any, keys: jax.Array, lazy: bool) -> tuple[Any, Any]:
    """(states, observations or None for lazy envs) of a reset of every env."""
    if lazy:
        return jax.vmap(env.reset_state, in_axes=(0, None))(keys, params), None
    obs, states = jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)
    return states, obs


def _step_same(
    env: Any, params: Any, key: jax.Array, states: Any, actions: jax.Array, reset_all: jax.Array
):
    """One SAME_STEP step of the batch: `step_env` from `states` with `actions`, the time
    limit, and `reset_env` where the episode ended: (key, next states, (obs, reward,
    terminated, truncated, info), final observations). `reset_all` (a bool scalar) resets
    every env instead: `reset` runs this same program (then only the observations and states
    are meaningful), so an env and batch size compile once. For lazy envs the kept states are
    observed, and the ended ones too on steps where an episode ended (`_observe_twice`)."""
    lazy = _is_lazy(env)
    key, k_reset, st, final_obs, reward, terminated, truncated, info = _batch_transition(
        env, params, key, states, actions
    )
    done = terminated | truncated | reset_all
    fresh, fresh_obs = _batch_reset(env, params, k_reset, lazy)
    next_states = _select(done, fresh, st)
    if lazy:
        obs, final_obs = _observe_twice(env, params, next_states, st, done.any() & ~reset_all)
    else:
        obs = _select(done, fresh_obs, final_obs)
    return key, next_states, (obs, reward, terminated, truncated, info), final_obs


def _step_next(
    env: Any, params: Any, key: jax.Array, states: Any, actions: jax.Array, resets: jax.Array
):
    """One NEXT_STEP step of the batch: the envs in `resets` (bool (n,): those whose episode
    ended at the last step, or all for `reset`) are reset, with reward 0, both flags False and
    their info zeroed; the others step from `states` with `actions` and the time limit:
    (key, next states, (obs, reward, terminated, truncated, info), None)."""
    lazy = _is_lazy(env)
    key, k_reset, st, obs, reward, terminated, truncated, info = _batch_transition(
        env, params, key, states, actions
    )
    fresh, fresh_obs = _batch_reset(env, params, k_reset, lazy)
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
    one env (`num_envs` None: `_step_one`, and `_reset_one` for envs that are not lazy) or
    `num_envs` envs (`_step_next` or `_step_same` by `mode`, which also reset them)."""

    def __init__(
        self,
        env: Any,
        params: Any,
        action_space: gym_spaces.Space,
        num_envs: int | None,
        mode: AutoresetMode | None,
    ):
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
        program = {
            None: _step_one,
            AutoresetMode.NEXT_STEP: _step_next,
            AutoresetMode.SAME_STEP: _step_same,
        }[mode]
        inputs = (actions, jax.ShapeDtypeStruct(flag_shape, np.bool_))
        self.step_program = _Program(program, env, params, self.codec, inputs)
        self.reset_program = (
            _Program(_reset_one, env, params, self.codec, ())
            if num_envs is None and not _is_lazy(env)
            else None
        )
        self.reset_flag = np.ones(flag_shape, np.bool_)

    def reset(self, seed: int | None) -> np.ndarray:
        """Reset (the key restarted from `seed` if given): the observation(s), a read-only
        view."""
        carry = self.carry
        if seed is not None:
            carry = carry.copy()
            carry[: self._key_nbytes] = _key_bytes(seed)
        if self.reset_program is not None:
            self.carry, obs, _ = self.reset_program(carry)
        else:
            self.carry, (obs, *_), _ = self.step_program(carry, self.zero_actions, self.reset_flag)
        self.started = True
        return obs

    def step(self, actions: np.ndarray, flag: np.ndarray) -> tuple[Any, Any]:
        """(outputs, side) of one step with checked `actions` and the program's flag(s)."""
        if not self.started:
            raise RuntimeError("step() before reset(): call reset() first")
        self.carry, out, side = self.step_program(self.carry, actions, flag)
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
    """(`state -> uint8 (H, W, 3)` for one unbatched state, or None where the env has no picture;
    whether that picture is the observation), from the env's registry row (`EnvRow.frame`,
    `EnvRow.frame_is_obs`)."""
    row = env_row(env_id)
    frame = None if row.frame is None else resolve(row.frame)(env, params)
    is_obs = frame is not None and row.frame_is_obs is not None
    return frame, is_obs and bool(resolve(row.frame_is_obs)(params))


def _render_modes(env_id: str, frame: Any, render_mode: str | None) -> list[str]:
    """The render modes an env offers; a `ValueError` when `render_mode` is not one of them."""
    modes = [] if frame is None else ["rgb_array"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(
            f"render_mode {render_mode!r} for {env_id}: expected None or one of {modes}"
        )
    return modes


def _env_at(states: Any, i: int) -> Any:
    """Env `i`'s state of a batched state."""
    return jax.tree.map(lambda x: x[i], states)


class _CliffOnHost:
    """CliffCircular's `step_env` and time limit in plain Python on the host, read from the env
    module's own tables: the single env's step without a JAX call, whose dispatch and thread
    hand-offs would be most of the cost of a program this small. The state is Python ints (the
    visited track cells a bit mask), the observation a row of the env's window tables with the
    episode's extra cliffs set. The rules draw no randomness (`synjax.envs.cliff_circular`), so
    a step draws no key; resets stay the env's jitted `reset_env`. `tests/test_gymnasium.py`
    checks every step against `step_env`."""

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


# Gymnasium's vector wrappers that, before 1.4, handle NEXT_STEP only (module docstring).
_NEXT_STEP_ONLY = (
    (gym.vector.VectorObservationWrapper, gym.wrappers.vector.RecordEpisodeStatistics)
    if GYMNASIUM_VERSION < (1, 4)
    else ()
)


class _SameStepMetadata(dict):
    """A SAME_STEP vector env's metadata. The wrappers of `_NEXT_STEP_ONLY` read
    `metadata["autoreset_mode"]` in their constructors (the observation wrappers then fail a
    bare `assert`; `RecordEpisodeStatistics` would record wrong statistics): read from one of
    them, it raises a `ValueError` saying why and what to use instead."""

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
    """What both adapters share: the env and its params, spaces, render modes, spec, runner,
    and `reset`."""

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
        self._runner = _Runner(self.env, self.env_params, action_space, num_envs, mode)
        self._obs: np.ndarray | None = None  # the last observation(s) returned, read-only
        return obs_space, action_space

    @property
    def spec(self) -> EnvSpec | None:
        """The env's spec, whose `max_episode_steps` is the env's own time limit."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        # `gymnasium.make` sets the registered spec, which leaves `max_episode_steps` None
        # (module docstring): the env's own limit goes in
        if spec is not None and spec.max_episode_steps is None:
            spec = dataclasses.replace(spec, max_episode_steps=self.max_episode_steps)
        self._spec = spec

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start new episodes: (observation(s), {}); `seed` restarts the key (module
        docstring). A bad `seed` or `options` is refused before anything is reset."""
        _check_options(options)
        seed = _check_seed(seed)
        self._obs = self._runner.reset(seed)
        super().reset(seed=seed)  # gymnasium's: seeds `np_random`
        return self._obs.copy(), {}


class SynjaxEnv(_Adapter, gym.Env):
    """One synjax/gymnax env as a `gymnasium.Env` (no auto-reset; see the module docstring).

    Args:
        env_id: an id `synjax.make` knows.
        render_mode: None or "rgb_array" (where `metadata["render_modes"]` has it).
        **env_kwargs: passed to `synjax.make(env_id, ...)`.
    """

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
        """Start an episode: (observation, {}); `seed` restarts the key (module docstring)."""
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
    """`num_envs` copies of a synjax/gymnax env as one `gymnasium.vector.VectorEnv`, stepped by
    one jitted, vmapped call (NEXT_STEP or SAME_STEP auto-reset; see the module docstring).

    Args:
        env_id: an id `synjax.make` knows.
        num_envs: the batch size, >= 1.
        render_mode: None or "rgb_array" (where `metadata["render_modes"]` has it).
        autoreset_mode: one of `AUTORESET_MODES` (or its value), NEXT_STEP by default.
        **env_kwargs: passed to `synjax.make(env_id, ...)`.
    """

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
        """Reset every env: (observations, {}); `seed` restarts the key (module docstring)."""
        out = super().reset(seed=seed, options=options)
        self._pending = np.zeros(self.num_envs, np.bool_)
        return out

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """(observations, rewards, terminations, truncations, infos) of one auto-resetting step
        of every env; `actions` has the shape of `action_space` (num_envs, ...)."""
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
    """One env as a `gymnasium.Env`; `env_kwargs` as for `synjax.make` (module docstring).
    This is the env to give Stable-Baselines3 (`PPO("MlpPolicy", make(...))`, or
    `make_vec_env(lambda: make(...), n_envs=n)`): SB3 takes a `gymnasium.Env` or its own
    `VecEnv`, not a `gymnasium.vector.VectorEnv` such as `make_vec`'s.

    Raises:
        ValueError: an unknown `env_id` (listing the known ones), bad `env_kwargs` (as
            `synjax.make` reports them) or an unsupported `render_mode`.
        RuntimeError: in a process forked from one running JAX (module docstring).
    """
    return SynjaxEnv(env_id, render_mode=render_mode, **env_kwargs)


def make_vec(
    env_id: str,
    num_envs: int,
    render_mode: str | None = None,
    autoreset_mode: AutoresetMode | str = AUTORESET_MODES[0],
    **env_kwargs: Any,
) -> SynjaxVectorEnv:
    """`num_envs` envs as one `gymnasium.vector.VectorEnv` (one jitted call per step; NEXT_STEP
    auto-reset by default, or `autoreset_mode=AutoresetMode.SAME_STEP`); `env_kwargs` as for
    `synjax.make` (module docstring). For Gymnasium-vector and CleanRL-style loops; not for
    Stable-Baselines3, which takes `make`'s env (SB3 says a `VectorEnv` is "not a Gymnasium
    environment").

    Raises:
        ValueError: `num_envs` < 1, an `autoreset_mode` not offered, an unknown `env_id`, bad
            `env_kwargs` or `render_mode`.
        RuntimeError: in a process forked from one running JAX (module docstring).
    """
    return SynjaxVectorEnv(
        env_id, num_envs, render_mode=render_mode, autoreset_mode=autoreset_mode, **env_kwargs
    )


def _register() -> None:
    """Register every synjax id with Gymnasium as `synjax/<id>` (once); `max_episode_steps` is
    left None (module docstring)."""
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
