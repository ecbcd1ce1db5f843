"""Gymnasium 1.x adapters over the jitted synjax (and gymnax) environments.

    from synjax.gymnasium import make, make_vec

    envs = make_vec("CliffCircular-v0", num_envs=64)              # a gymnasium.vector.VectorEnv
    obs, infos = envs.reset(seed=0)                               # float32 (64, 25)
    obs, rewards, terminations, truncations, infos = envs.step(envs.action_space.sample())
    env = make("River-v0", obs_mode="state", render_mode="rgb_array")   # a gymnasium.Env

`env_id` and `env_kwargs` are what `synjax.make` accepts (synjax ids with their `EnvParams`
overrides and options, e.g. River's `obs_mode="state"|"rgb"`, `img_size`, `river_path`; any
gymnax id). The ids are also registered with Gymnasium as `synjax/<id>`, so
`gymnasium.make("synjax/CliffCircular-v0")` and `gymnasium.make_vec("synjax/CliffCircular-v0",
num_envs=8, vectorization_mode="vector_entry_point")` build these classes.

**Vector env** (`SynjaxVectorEnv`): the whole batch is one jitted, vmapped call per `step` (and
per `reset`, which runs the same compiled program); numpy arrays come out: observations of `observation_space` (the single space
batched, e.g. float32 (num_envs, 25)), rewards float32 (num_envs,), terminations and
truncations bool (num_envs,) kept apart as gymnax 1.0 gives them (both may be True), infos as
Gymnasium batches them (each key an array over the envs, with a bool mask `_key`).

**Autoreset: `AutoresetMode.SAME_STEP`**, the gymnax auto-reset itself: an env whose episode
ends in a step is reset within that step, so the observation returned for it is the first one
of its next episode. The last observation of the ended episode is in `infos["final_obs"]` (an
object array over the envs, holding the env's observation where `infos["_final_obs"]` is True
and None elsewhere) and that step's info in `infos["final_info"]`, as `SyncVectorEnv` gives
them in this mode; the top-level infos then belong to the new episode, so their masks are False
for the envs just reset (the values are kept). The adapter calls the env's own `step_env` and
`reset_env` (for envs with `transition`/`reset_state`/`get_obs`, such as River, it observes the
kept state once and the ended states only on steps where an episode ended), so the final
observation is exactly the one `step_env` gives for that state and action. Per env, the step's
key is split into a step key and a reset key, as gymnax's `step` does.

**Single env** (`SynjaxEnv`): one env, no auto-reset (stepping an ended episode is an error):
`step_env` and the time limit, and `reset_env`, jitted (for River in one program); the reward a
Python float, the flags Python bools, the info's values numpy scalars.

**Seeding**: `reset(seed=s)` (an int in [0, 2**32)) sets the JAX key to `jax.random.key(s)`,
so the same seed and the same actions give the same trajectory; `reset()` without a seed
continues from the internal key, which starts from OS entropy. The keys of one `make_vec`
batch are split from one key, so a seed gives different episodes to the different envs.

**Spaces**: gymnax `Discrete(n)` -> `gymnasium.spaces.Discrete(n)` (int64), synjax
`MultiDiscrete(nvec)` -> `MultiDiscrete(nvec)` (int64), `Box` -> `Box` with the env's bounds
and dtype (CliffCircular float32 [0, 1]; River rgb uint8 [0, 255], River state float32 with
finite bounds); other spaces (gymnax `Dict`, `Tuple`) are refused. Actions are checked against
the action space (shape, integer dtype, range) and rejected with an error naming the value and
what was expected.

**Rendering** (`render_mode="rgb_array"`): CliffCircular's top-down grid picture
(`render_rgb`, uint8 (192, 192, 3)) and River's camera frame (uint8 (img_height, img_width,
3): the observation itself in `rgb` mode); the vector env renders a tuple of every env's frame.

Gymnasium is synjax's optional extra `synjax[gymnasium]` (gymnax 1.0 itself depends on it, so it
is usually there already); no other synjax module imports it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

try:
    import gymnasium as gym
    from gymnasium import spaces as gym_spaces
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector.utils import batch_space
except ImportError as e:  # missing, or a 0.x Gymnasium without AutoresetMode
    raise ImportError(
        "synjax.gymnasium needs Gymnasium 1.x (gymnasium>=1.0,<2): "
        "pip install 'synjax[gymnasium]'"
    ) from e

import jax
import jax.numpy as jnp
import numpy as np

import synjax
from synjax.envs.spaces import MultiDiscrete

__all__ = ["SynjaxEnv", "SynjaxVectorEnv", "make", "make_vec", "to_gymnasium_space"]

MAX_SEED = 2**32  # seeds are 32-bit: jax.random.key keeps the low 32 bits of larger ones
RENDER_FPS = 10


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
        raise ValueError(f"{subject} is out of the action space {space}: expected {_expected(space)}")
    return a.astype(np.int32) if discrete else a


def _seed_key(seed: Any) -> jax.Array:
    """`jax.random.key(seed)`, after checking `seed` is an int in [0, MAX_SEED)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not (
        0 <= int(seed) < MAX_SEED
    ):
        raise ValueError(f"seed {seed!r}: expected None or an int in [0, 2**32)")
    return jax.random.key(int(seed))


def _entropy_key() -> jax.Array:
    """A key from OS entropy (the internal key before any seed)."""
    return jax.random.key(int(np.random.default_rng().integers(MAX_SEED)))


def _check_options(options: dict[str, Any] | None) -> None:
    if options:
        raise ValueError(f"reset options {options!r}: the adapter takes none (None or {{}})")


# ---------------------------------------------------------------------------------------------
# environments and their jitted programs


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


class _Step(NamedTuple):
    """What a step program gives (leading axis num_envs for the batch program)."""

    key: jax.Array  # the next internal key
    states: Any  # the states kept: after the auto-reset (batch program)
    obs: jax.Array  # of `states`
    reward: jax.Array  # float32
    terminated: jax.Array  # bool
    truncated: jax.Array  # bool
    final_obs: jax.Array  # `step_env`'s observations (batch, lazy envs: zeros if none ended)
    info: dict[str, jax.Array]  # `step_env`'s info


@functools.partial(jax.jit, static_argnames=("env",))
def _reset_one(env: Any, key: jax.Array, params: Any) -> tuple[jax.Array, jax.Array, Any]:
    """(next key, observation, state) of one env's `reset_env`."""
    key, sub = jax.random.split(key)
    obs, state = env.reset_env(sub, params)
    return key, obs, state


@functools.partial(jax.jit, static_argnames=("env",))
def _step_one(
    env: Any, key: jax.Array, state: Any, action: jax.Array, params: Any, reset: jax.Array
) -> _Step:
    """One step of one env: `step_env` from `state` with `action` and the time limit, no
    auto-reset.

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
    return _Step(key, state, obs, reward, terminated, truncated, obs, info)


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


@functools.partial(jax.jit, static_argnames=("env",))
def _step_batch(
    env: Any, key: jax.Array, states: Any, actions: jax.Array, params: Any, reset_all: jax.Array
) -> _Step:
    """One auto-resetting step of every env of the batch: `step_env` from `states` with
    `actions`, the time limit, and `reset_env` where the episode ended. Per env, its key is
    split into a step key and a reset key, as gymnax's `step` does.

    For envs that observe their state apart (`_is_lazy`), the kept states are observed, and the
    ended ones too on steps where an episode ended (`_observe_twice`). `reset_all` (a bool
    scalar) resets every env instead: `reset` runs this same program (then only the
    observations and states are meaningful), so an env and batch size compile once.
    """
    key, sub = jax.random.split(key)
    pairs = jax.vmap(jax.random.split)(jax.random.split(sub, actions.shape[0]))  # (n, 2) keys
    k_step, k_reset = pairs[:, 0], pairs[:, 1]
    batch = functools.partial(jax.vmap, in_axes=(0, 0, 0, None))
    each = functools.partial(jax.vmap, in_axes=(0, None))
    if _is_lazy(env):
        st, reward, terminated, info = batch(env.transition)(k_step, states, actions, params)
        truncated = each(env.is_truncated)(st, params)
        done = terminated | truncated | reset_all
        next_states = _select(done, each(env.reset_state)(k_reset, params), st)
        obs, final_obs = _observe_twice(env, params, next_states, st, done.any() & ~reset_all)
    else:
        final_obs, st, reward, terminated, info = batch(env.step_env)(
            k_step, states, actions, params
        )
        truncated = each(env.is_truncated)(st, params)
        done = terminated | truncated | reset_all
        fresh_obs, fresh = each(env.reset_env)(k_reset, params)
        next_states, obs = _select(done, (fresh, fresh_obs), (st, final_obs))
    return _Step(key, next_states, obs, reward, terminated, truncated, final_obs, info)


class _Runner:
    """An env's internal key and states, stepped with checked actions: one env by `_step_one`
    (and `_reset_one`; `num_envs` None), or `num_envs` envs by `_step_batch`."""

    def __init__(
        self, env: Any, params: Any, action_space: gym_spaces.Space, num_envs: int | None
    ):
        self.env, self.params, self.num_envs = env, params, num_envs
        self.key = _entropy_key()
        self.states: Any = None  # None before the first reset
        discrete = isinstance(action_space, gym_spaces.Discrete | gym_spaces.MultiDiscrete)
        batch = () if num_envs is None else (num_envs,)
        self._zero_actions = np.zeros(  # `_check_actions`'s dtype: the step's program
            (*batch, *action_space.shape), np.int32 if discrete else action_space.dtype
        )
        self._flags = {flag: jnp.bool_(flag) for flag in (False, True)}  # made once: costly

    def reset(self, seed: int | None) -> jax.Array:
        """Reset (the key restarted from `seed` if given): the observation(s)."""
        if seed is not None:
            self.key = _seed_key(seed)
        if self.num_envs is None and not _is_lazy(self.env):
            self.key, obs, self.states = _reset_one(self.env, self.key, self.params)
            return obs
        if self.states is None:  # zeros of the states' shapes: the reset starts from them
            reset, keys = self.env.reset_env, jax.random.key(0)
            if self.num_envs is not None:
                reset = jax.vmap(reset, in_axes=(0, None))
                keys = jax.random.split(keys, self.num_envs)
            shapes = jax.eval_shape(reset, keys, self.params)[1]
            self.states = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        return self._run(self._zero_actions, reset=True).obs

    def step(self, actions: np.ndarray) -> _Step:
        """One step with checked `actions`."""
        if self.states is None:
            raise RuntimeError("step() before reset(): call reset() first")
        return self._run(actions, reset=False)

    def _run(self, actions: np.ndarray, reset: bool) -> _Step:
        program = _step_one if self.num_envs is None else _step_batch
        out = program(self.env, self.key, self.states, actions, self.params, self._flags[reset])
        self.key, self.states = out.key, out.states
        return out


@functools.partial(jax.jit, static_argnames=("env",))
def _camera(env: Any, state: Any, params: Any) -> jax.Array:
    """River's camera frame of one state, uint8 (img_height, img_width, 3)."""
    return env.render(state, params)


def _frame_fn(env: Any, params: Any) -> Callable[[Any], np.ndarray] | None:
    """`state -> uint8 (H, W, 3)` for one (unbatched) state, or None where the env has no
    picture (gymnax envs, River's latent mode)."""
    from synjax.envs.cliff_circular import CliffCircular, render_rgb
    from synjax.envs.river.env import RiverEnv

    if isinstance(env, CliffCircular):
        return render_rgb
    if isinstance(env, RiverEnv):
        return lambda state: np.asarray(_camera(env, state, params))
    return None


def _frame_is_obs(env: Any, params: Any) -> bool:
    """Whether the frame is the observation (River's rgb mode: the camera image)."""
    from synjax.envs.river.env import RiverEnv

    return isinstance(env, RiverEnv) and params.obs_mode == "rgb"


def _render_modes(env_id: str, frame: Any, render_mode: str | None) -> list[str]:
    """The render modes an env offers; a `ValueError` when `render_mode` is not one of them."""
    modes = [] if frame is None else ["rgb_array"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode {render_mode!r} for {env_id}: expected None or one of {modes}")
    return modes


def _env_at(states: Any, i: int) -> Any:
    """Env `i`'s state of a batched state."""
    return jax.tree.map(lambda x: x[i], states)


def _spec(env_id: str, kwargs: dict[str, Any]) -> EnvSpec:
    """The spec Gymnasium needs to make this env again (`check_env` makes one per render mode)."""
    return EnvSpec(
        id=f"synjax/{env_id}",
        entry_point=make,
        nondeterministic=False,
        order_enforce=False,
        disable_env_checker=True,
        kwargs={"env_id": env_id, **kwargs},
    )


class _Adapter:
    """What both adapters share: the env and its params, spaces, render modes, spec, runner,
    and `reset`."""

    def _setup(
        self, env_id: str, render_mode: str | None, env_kwargs: dict[str, Any], num_envs: int | None
    ) -> tuple[gym_spaces.Space, gym_spaces.Space]:
        """Set the shared attributes; returns one env's (observation space, action space)."""
        self.env, self.env_params = _build(env_id, env_kwargs)
        self.env_id = env_id
        self._frame = _frame_fn(self.env, self.env_params)
        self._frame_is_obs = _frame_is_obs(self.env, self.env_params)
        self.metadata = {
            "render_modes": _render_modes(env_id, self._frame, render_mode),
            "render_fps": RENDER_FPS,
        }
        self.render_mode = render_mode
        self.spec = _spec(env_id, {"render_mode": render_mode, **env_kwargs})
        obs_space = to_gymnasium_space(self.env.observation_space(self.env_params))
        action_space = to_gymnasium_space(self.env.action_space(self.env_params))
        self._runner = _Runner(self.env, self.env_params, action_space, num_envs)
        self._obs: jax.Array | None = None  # the last observation(s) returned
        return obs_space, action_space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start new episodes: (observation(s), {}); `seed` restarts the key (module
        docstring)."""
        _check_options(options)
        self._obs = self._runner.reset(seed)
        super().reset(seed=seed)  # gymnasium's: seeds `np_random`
        return np.array(self._obs), {}


class SynjaxEnv(_Adapter, gym.Env):
    """One synjax/gymnax env as a `gymnasium.Env` (no auto-reset; see the module docstring).

    Args:
        env_id: an id `synjax.make` knows.
        render_mode: None or "rgb_array" (where `metadata["render_modes"]` has it).
        **env_kwargs: passed to `synjax.make(env_id, ...)`.
    """

    def __init__(self, env_id: str, render_mode: str | None = None, **env_kwargs: Any):
        self.observation_space, self.action_space = self._setup(
            env_id, render_mode, env_kwargs, None
        )
        self._ended = True

    @property
    def state(self) -> Any:
        """The gymnax state of the current episode (None before the first reset)."""
        return self._runner.states

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: (observation, {}); `seed` restarts the key (module docstring)."""
        out = super().reset(seed=seed, options=options)
        self._ended = False
        return out

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """(observation, reward, terminated, truncated, info) of `step_env` and the time limit."""
        if self._ended:
            raise RuntimeError(
                "step() before reset() or after the episode ended (terminated or truncated): "
                "call reset() first"
            )
        out = self._runner.step(_check_actions(action, self.action_space, None))
        self._obs = out.obs
        obs, reward, terminated, truncated, info = jax.device_get(
            (out.obs, out.reward, out.terminated, out.truncated, out.info)
        )
        terminated, truncated = bool(terminated), bool(truncated)
        self._ended = terminated or truncated
        info = {k: v[()] for k, v in info.items()}  # 0-d arrays as numpy scalars
        return np.array(obs), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame, uint8 (H, W, 3), when `render_mode="rgb_array"`; else None."""
        if self.render_mode is None or self._obs is None:
            return None
        return np.array(self._obs) if self._frame_is_obs else self._frame(self.state)


class SynjaxVectorEnv(_Adapter, gym.vector.VectorEnv):
    """`num_envs` copies of a synjax/gymnax env as one `gymnasium.vector.VectorEnv`, stepped by
    one jitted, vmapped call (SAME_STEP auto-reset; see the module docstring).

    Args:
        env_id: an id `synjax.make` knows.
        num_envs: the batch size, >= 1.
        render_mode: None or "rgb_array" (where `metadata["render_modes"]` has it).
        **env_kwargs: passed to `synjax.make(env_id, ...)`.
    """

    def __init__(
        self, env_id: str, num_envs: int, render_mode: str | None = None, **env_kwargs: Any
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs {num_envs!r}: expected an int >= 1")
        self.num_envs = int(num_envs)
        obs_space, action_space = self._setup(env_id, render_mode, env_kwargs, self.num_envs)
        self.metadata["autoreset_mode"] = AutoresetMode.SAME_STEP
        self.single_observation_space, self.single_action_space = obs_space, action_space
        self.observation_space = batch_space(obs_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)

    @property
    def states(self) -> Any:
        """The batched gymnax state (leading axis num_envs; None before the first reset)."""
        return self._runner.states

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """(observations, rewards, terminations, truncations, infos) of one auto-resetting step
        of every env; `actions` has the shape of `action_space` (num_envs, ...)."""
        out = self._runner.step(_check_actions(actions, self.single_action_space, self.num_envs))
        obs, reward, terminated, truncated, info = jax.device_get(
            (out.obs, out.reward, out.terminated, out.truncated, out.info)
        )
        done = terminated | truncated
        infos: dict[str, Any] = {}
        for k, v in info.items():  # the top level belongs to the returned (new) episodes
            infos[k], infos[f"_{k}"] = np.array(v), ~done
        if done.any():
            final = np.array(out.final_obs)
            boxed = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                boxed[i] = final[i]  # views of this step's own copy
            final_info: dict[str, Any] = {}
            for k, v in info.items():
                final_info[k], final_info[f"_{k}"] = np.array(v), done.copy()
            infos.update(final_obs=boxed, _final_obs=done.copy(), final_info=final_info,
                         _final_info=done.copy())  # fmt: skip
        self._obs = out.obs
        return np.array(obs), np.array(reward), np.array(terminated), np.array(truncated), infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every env's current frame, uint8 (H, W, 3) each, when `render_mode="rgb_array"`."""
        if self.render_mode is None or self._obs is None:
            return None
        if self._frame_is_obs:
            return tuple(np.array(self._obs))
        return tuple(self._frame(_env_at(self.states, i)) for i in range(self.num_envs))


def make(env_id: str, render_mode: str | None = None, **env_kwargs: Any) -> SynjaxEnv:
    """One env as a `gymnasium.Env`; `env_kwargs` as for `synjax.make` (module docstring).

    Raises:
        ValueError: an unknown `env_id` (listing the known ones), bad `env_kwargs` (as
            `synjax.make` reports them) or an unsupported `render_mode`.
    """
    return SynjaxEnv(env_id, render_mode=render_mode, **env_kwargs)


def make_vec(
    env_id: str, num_envs: int, render_mode: str | None = None, **env_kwargs: Any
) -> SynjaxVectorEnv:
    """`num_envs` envs as one `gymnasium.vector.VectorEnv` (SAME_STEP auto-reset, one jitted
    call per step); `env_kwargs` as for `synjax.make` (module docstring).

    Raises:
        ValueError: `num_envs` < 1, an unknown `env_id`, bad `env_kwargs` or `render_mode`.
    """
    return SynjaxVectorEnv(env_id, num_envs, render_mode=render_mode, **env_kwargs)


def _register() -> None:
    """Register every synjax id with Gymnasium as `synjax/<id>` (once)."""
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
