"""Human demonstrations at the keyboard, without HTTP: `TeleopEngine` (an env and its compiled
reset and step, shared by sessions and tests) and `TeleopSession` (one person's recording, by
the reference's protocol; thread-safe, as the HTTP server calls it from several threads).

Specification/details: docs/demonstrations.md#recording-your-own-demonstrations
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from synjax.data.demos import (
    REQUIRED_KEYS,
    Demonstrations,
    load_demonstrations,
    validate_arrays,
)
from synjax.registry import env_row, registered_ids, resolve

# jax and the envs are imported where they are used: importing synjax.teleop (its --help, a
# bad flag's error) loads neither.

__all__ = [
    "ActionError",
    "CLIFF_KEYS",
    "RIVER_BRANCHES",
    "TeleopEngine",
    "TeleopError",
    "TeleopSession",
    "make_teleop_env",
    "parse_action",
]

# The reference's keyboard: one pair of keys per River action branch (first key: choice 0,
# second: choice 2; neither: 1, "nothing"), in branch order.
RIVER_BRANCHES = (
    ("altitude", ("W", "S"), ("up 1 m", "down 1 m")),
    ("yaw", ("A", "D"), ("turn left 10°", "turn right 10°")),
    ("forward", ("I", "K"), ("forward 1 m", "back 1 m")),
    ("sideways", ("J", "L"), ("left 0.5 m", "right 0.5 m")),
)
# CliffCircular: (key as the browser names it, action, what it does).
CLIFF_KEYS = (
    (" ", 0, "no move"),
    ("ArrowUp", 1, "up"),
    ("ArrowRight", 2, "right"),
    ("ArrowDown", 3, "down"),
    ("ArrowLeft", 4, "left"),
)
MAP_MAX_PX = 480  # the river map is sent at most this wide or tall
PATH_MAX = 4000  # positions of the current episode kept for the map's trace


class TeleopError(ValueError):
    """A setting or file the teleop cannot work with (the message says what and why)."""


class ActionError(ValueError):
    """An action that is not one of the env's (the message names the value and what is expected)."""


def parse_action(value: Any, action_dims: tuple[int, ...], branch_names: tuple[str, ...] = ()):
    """`value` (JSON: an int for a one-branch space, a list of ints per branch) as an int32
    array; an `ActionError` names a bad one and what an action of this env is."""
    k = len(action_dims)
    if k == 1:
        expected = f"an integer 0..{action_dims[0] - 1} (Discrete({action_dims[0]}))"
    else:
        names = f" ({', '.join(branch_names)})" if branch_names else ""
        expected = (
            f"a list of {k} integers, one per branch{names}, branch i in "
            f"0..n_i - 1 (MultiDiscrete({list(action_dims)}))"
        )
    items = value if isinstance(value, list) else [value]
    if k == 1 and isinstance(value, list) and len(value) != 1:
        raise ActionError(f"action {value!r}: expected {expected}")
    if len(items) != k or any(isinstance(v, bool) or not isinstance(v, int) for v in items):
        raise ActionError(f"action {value!r}: expected {expected}")
    for i, (v, n) in enumerate(zip(items, action_dims, strict=True)):
        if not 0 <= v < n:
            where = (
                ""
                if k == 1
                else f": branch {i}"
                + (f" ({branch_names[i]})" if branch_names else "")
                + f" has {v}"
            )
            raise ActionError(f"action {value!r}{where}: out of range; expected {expected}")
    return np.asarray(items if k > 1 else items[0], np.int32)


TELEOP_KINDS = ("river", "cliff")  # the pages the teleop has: a registry row names one


def make_teleop_env(
    env_id: str,
    *,
    river_path: str | os.PathLike | None = None,
    img_size: int = 128,
    max_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    river: int | str | None = None,
) -> tuple[str, tuple]:
    """`(kind, (env, params))` for the teleop: kind "river" (camera frames of `img_size`) or
    "cliff"; `env_kwargs` the env's other options (`synjax.make`'s); `river` (an int, or the
    command line's text of one) which river of a bank to fly alone (its row's `TeleopRiver`).
    Quick, so that a command line calls it first: a broken `river_path` is a `RiverFileError`
    (a `ValueError`), an id the teleop does not serve or a bad `river` a `TeleopError`."""
    import synjax

    row = env_row(env_id)
    kind = row.teleop
    if kind not in TELEOP_KINDS:
        served = [i for i in registered_ids() if env_row(i).teleop in TELEOP_KINDS]
        raise TeleopError(
            f"--env {env_id}: the teleop has no page for it; it knows {', '.join(served)} "
            f"(an env registered with teleop= one of {TELEOP_KINDS})"
        )
    own: dict[str, Any] = {}  # the options the teleop sets itself
    if kind == "river":
        if (env_kwargs or {}).get("randomize", False) is not False:
            raise TeleopError(
                f"--env-kwargs randomize={env_kwargs['randomize']!r}: the teleop flies and "
                "records the canonical look (a state's drawn look is not recorded)"
            )
        own.update(obs_mode="rgb", img_size=int(img_size))
        if river_path is not None:
            own["river_path"] = str(river_path)
    elif river_path is not None:
        raise TeleopError(f"--river-path is for River ids, not {env_id}")
    if max_steps is not None:
        own["max_steps_in_episode"] = int(max_steps)
    env_kwargs = dict(env_kwargs or {})
    clash = sorted(set(env_kwargs) & set(own))
    if clash:
        raise TeleopError(
            f"--env-kwargs {', '.join(f'{k}={env_kwargs[k]!r}' for k in clash)}: the teleop "
            "sets it (--img-size, --river-path, --max-steps; obs_mode is rgb, the page's camera)"
        )
    kwargs = {**env_kwargs, **own}
    choice = row.teleop_river
    if choice is None:
        if river is not None:
            banks = [i for i in registered_ids() if env_row(i).teleop_river is not None]
            raise TeleopError(
                f"--river {river}: {env_id} has one river; --river picks one of the rivers of "
                f"{', '.join(banks)}"
            )
        return kind, synjax.make(env_id, **kwargs)
    if "river_path" in own:
        raise TeleopError(
            f"--river-path: {env_id} flies one of its own rivers (--river I); a river file "
            "flies as River-file-v0"
        )
    n = resolve(choice.count)(**kwargs)
    return kind, resolve(choice.build)(_river_index(env_id, river, n), **kwargs)


def _river_index(env_id: str, value: int | str | None, n: int) -> int:
    """`value` (an int, or its text) as the index of one of a bank's `n` rivers; a
    `TeleopError` naming it and the range when it is missing or not one."""
    expected = (
        f"expected an int in 0..{n - 1} (its {n} rivers; n_rivers, river_seed and split in "
        "--env-kwargs choose the bank)"
    )
    if value is None:
        raise TeleopError(f"--env {env_id} flies one river of its bank: give --river I, {expected}")
    index = value
    if isinstance(value, str):
        try:
            index = int(value)
        except ValueError:
            index = None
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < n:
        raise TeleopError(f"--river {value} for {env_id}: {expected}")
    return int(index)


class TeleopEngine:
    """An env for teleoperation, its compiled reset and step: a River id (`river_path`
    optional; a bank's `river`) or `CliffCircular-v0`, with `make_teleop_env`'s `options`
    (`img_size` the camera frame's side, `max_steps` the time limit, `env_kwargs`)."""

    def __init__(self, env_id: str, **options: Any):
        import jax
        import jax.numpy as jnp

        self.kind, (self.env, self.params) = make_teleop_env(env_id, **options)
        self.env_id = env_id
        # What the page and the command line call it: a bank's river by its index and name.
        self.title = env_id
        if env_row(env_id).teleop_river is not None:
            self.title = f"{env_id} river {int(options['river'])} ({self.env.name})"
        self.max_steps = int(self.params.max_steps_in_episode)
        if self.kind == "river":
            from synjax.envs.river import env as river

            self.action_dims: tuple[int, ...] = tuple(river.NVEC)
            self.branch_names = tuple(b[0] for b in RIVER_BRANCHES)
            self.n_track = self.env.n_segments
            self.event_names = river.EVENT_NAMES
            self.failures = frozenset(river.EVENT_NAMES) - {"none", "lap"}
            self.idle_action = np.full(len(river.NVEC), river.NOTHING, np.int32)
            transition, observe = self._river_pieces()
        else:
            from synjax.envs import cliff_circular as cliff

            self.action_dims = (cliff.NUM_ACTIONS,)
            self.branch_names = ()
            self.n_track = cliff.N_TRACK
            self.event_names = ("none", "cliff", "lap")
            self.failures = frozenset({"cliff"})
            self.idle_action = np.int32(0)
            transition, observe = self._cliff_pieces()
        env, params = self.env, self.params
        start = getattr(env, "reset_state", None) or (lambda k, p: env.reset_env(k, p)[1])

        def program(key, state, action, reset):
            """A step from `state` or (`reset`) a random start, then the frame and recorded
            observation of the state reached: one program, so the camera compiles once."""
            nxt, reward, terminated, event = transition(key, state, action)
            fresh = start(key, params)
            nxt = jax.tree.map(lambda f, n: jnp.where(reset, f, n), fresh, nxt)
            frame, obs = observe(nxt)
            return nxt, reward, terminated, event, frame, obs

        self._program = jax.jit(program)
        # A state to pass on a reset (ignored there), and the per-row shapes of the state's
        # fields (a recording to continue must have them).
        self._blank = jax.tree.map(
            lambda x: jnp.zeros(x.shape, x.dtype),
            jax.eval_shape(start, jax.random.PRNGKey(0), params),
        )
        self.state_shapes = {k: v.shape for k, v in _state_arrays(self._blank).items()}
        # Compile now, so that the first key press is answered at once.
        jax.block_until_ready(self.reset(jax.random.PRNGKey(0)))

    def _river_pieces(self):
        env, params = self.env, self.params

        def transition(key, state, action):
            nxt, reward, terminated, info = env.transition(key, state, action, params)
            return nxt, reward, terminated, info["event"]

        return transition, lambda s: (env.render(s, params), env.state_vector(s))

    def _cliff_pieces(self):
        import jax.numpy as jnp

        from synjax.envs.cliff_circular import CLIFF_REWARD

        env, params = self.env, self.params

        def transition(key, state, action):
            _, nxt, reward, terminated, _ = env.step_env(key, state, action, params)
            event = jnp.where(reward == CLIFF_REWARD, 1, jnp.where(terminated, 2, 0))
            return nxt, reward, terminated, event

        def observe(state):
            obs = env.get_obs(state, params)
            return obs, obs

        return transition, observe

    def reset(self, key) -> tuple[Any, np.ndarray, np.ndarray]:
        """A random start: (state, frame, recorded observation)."""
        state, _, _, _, frame, obs = self._program(key, self._blank, self.idle_action, True)
        return state, np.asarray(frame), np.asarray(obs)

    def step(self, key, state, action: np.ndarray) -> dict[str, Any]:
        """One env step: next state, reward, terminated, event name, frame, observation."""
        nxt, reward, terminated, event, frame, obs = self._program(key, state, action, False)
        return {
            "state": nxt,
            "reward": float(reward),
            "terminated": bool(terminated),
            "event": self.event_names[int(event)],
            "frame": np.asarray(frame),
            "obs": np.asarray(obs),
        }

    # -- pictures for the page (host side) ----------------------------------------------------

    def frame_image(self, frame: np.ndarray) -> np.ndarray:
        """What the agent sees as uint8 RGB: the camera frame, or the 5 x 5 cliff window."""
        if self.kind == "river":
            return frame
        from synjax.envs.cliff_circular import COLOURS

        side = int(round(len(frame) ** 0.5))
        window = np.asarray(frame).reshape(side, side) > 0.5
        img = np.where(window[..., None], COLOURS["cliff"], COLOURS["walkable"]).astype(np.uint8)
        img[side // 2, side // 2] = COLOURS["agent"]
        return img

    def grid_image(self, state) -> np.ndarray | None:
        """CliffCircular's whole grid (cliffs, track, visited cells, the agent); None for River."""
        if self.kind != "cliff":
            return None
        from synjax.envs.cliff_circular import render_rgb

        return render_rgb(state, cell_px=16)

    def map_image(self) -> tuple[np.ndarray, tuple[float, float, float, float]] | None:
        """River: the world's colour field as a north-up map (row 0 = the largest z), at most
        `MAP_MAX_PX` a side, and its extent (x0, x1, z0, z1); None for CliffCircular."""
        if self.kind != "river":
            return None
        world = self.env.world
        stride = max(1, int(np.ceil(max(world.colour.shape[:2]) / MAP_MAX_PX)))
        return world.colour[::-1][::stride, ::stride].copy(), world.extent

    def map_uv(self, state) -> tuple[float, float]:
        """The drone's position on the map as fractions (u right, v down) of its size."""
        x0, x1, z0, z1 = self.env.world.extent
        x, z = (float(v) for v in np.asarray(state.pos))
        return (x - x0) / (x1 - x0), (z1 - z) / (z1 - z0)

    def bridges_uv(self) -> list[list[list[float]]]:
        """Each bridge deck's corners on the map (fractions, as `map_uv`)."""
        if self.kind != "river":
            return []
        x0, x1, z0, z1 = self.env.world.extent
        out = []
        for bx in self.env.world.boxes:
            a, b, c = bx[6:8], np.array([bx[7], -bx[6]]), bx[[0, 2]]
            corners = [
                c + sa * bx[3] * a + sb * bx[5] * b
                for sa, sb in ((1, 1), (1, -1), (-1, -1), (-1, 1))
            ]
            out.append([[(p[0] - x0) / (x1 - x0), (z1 - p[1]) / (z1 - z0)] for p in corners])
        return out

    def end_reason(self, event: str) -> str:
        """Why an episode ended, for a person."""
        from synjax.envs.river.env import HEADING_LIMIT_DEG, IDLE_LIMIT

        text = {
            "bridge": "hit a bridge",
            "idle": f"more than {IDLE_LIMIT} idle steps in a row",
            "out_of_volume": "left the flight volume (the river's outline, 1 to 15 m above "
            "the water)",
            "heading": f"heading more than {HEADING_LIMIT_DEG:g}° off the river line",
            "no_progress": f"more than {IDLE_LIMIT} steps without progress",
            "lap": "a full lap: every segment visited",
            "cliff": "fell off a cliff",
        }
        if self.kind == "cliff" and event == "lap":
            return "a full lap: all 20 track cells visited"
        return text.get(event, event)


def _state_arrays(state) -> dict[str, np.ndarray]:
    """An env state's fields as host arrays, less those that are None (River's `look` in the
    canonical look: nothing to record)."""
    fields = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    return {k: np.asarray(v) for k, v in fields.items() if v is not None}


class _FileClaim:
    """An exclusive OS lock on `path + ".lock"`: one recording server per file. The lock goes
    with the process, so a killed server leaves no lock that blocks the next one."""

    def __init__(self, path: Path):
        self.path = path.with_name(path.name + ".lock")
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 64).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise TeleopError(
                f"{self.path.with_suffix('')}: another teleop server (pid {owner}) is recording "
                "into this file; stop it or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self._fd)
            self._fd = None


class TeleopSession:
    """One person's recording session on a `TeleopEngine` into `out` (continued when it holds
    a recording of the same env, else a `TeleopError`); `traj_len` recorded steps per
    trajectory (None: whole episodes); `seed` the resets' (None: from the OS)."""

    def __init__(
        self,
        engine: TeleopEngine,
        out: str | os.PathLike,
        *,
        traj_len: int | None,
        keep_failed: bool = False,
        seed: int | None = None,
    ):
        import jax

        if traj_len is not None and traj_len < 1:
            raise TeleopError(f"--traj-len {traj_len}: expected a positive number of steps")
        self.engine = engine
        self.out = Path(out)
        self.traj_len = traj_len
        self.keep_failed = bool(keep_failed)
        self.seed = int.from_bytes(os.urandom(4), "little") if seed is None else int(seed)
        self._lock = threading.RLock()
        self._claim = _FileClaim(self.out)
        self._claim.acquire()
        try:
            self._base = self._existing_recording()
        except BaseException:
            self._claim.release()
            raise
        self._kept: list[dict[str, np.ndarray]] = []
        self._key = jax.random.PRNGKey(self.seed)
        self.recorded = 0  # trajectories written this session
        self.discarded = 0
        self.episodes = 0
        self.last_end: str | None = None  # why the last episode or trajectory ended
        self.last_return: float | None = None  # and its return
        self.step_reward = 0.0
        self.message = ""
        self.last_action: list[int] | None = None
        self.reset()
        self.message = f"recording to {self.out}" + (
            f" (continuing its {self.base_trajectories} trajectories)" if self._base else ""
        )

    # -- the file ----------------------------------------------------------------------------

    def _existing_recording(self):
        """The demonstrations already in `out` (None when there is no file), checked to be a
        recording of this env that can be continued."""
        if not self.out.exists():
            return None
        demos = load_demonstrations(self.out)
        name = self.engine.env.name
        shapes = None if demos.states is None else {k: v.shape[1:] for k, v in demos.states.items()}
        if demos.env_name != name or shapes != self.engine.state_shapes:
            what = (
                "has no recorded states"
                if demos.states is None
                else f"holds states of {demos.env_name!r} {shapes}"
            )
            raise TeleopError(
                f"{self.out} exists and {what}, not a teleop recording of {name!r} to continue: "
                "choose another --out (nothing was changed)"
            )
        validate_arrays(
            {k: getattr(demos, k) for k in REQUIRED_KEYS},
            str(self.out),
            action_dims=self.engine.action_dims,
        )
        return demos

    @property
    def base_trajectories(self) -> int:
        return 0 if self._base is None else self._base.n_episodes

    def _save(self) -> None:
        """Write the base recording plus this session's kept trajectories to `out`."""
        parts = []
        first = 0
        if self._base is not None:
            b = self._base
            parts.append(
                {
                    "obs": b.obs,
                    "act": b.act,
                    "rew": b.rew,
                    "done": b.done,
                    "episode": b.episode,
                    "states": b.states,
                }
            )
            first = int(b.episode.max()) + 1
        for i, t in enumerate(self._kept):
            parts.append({**t, "episode": np.full(len(t["obs"]), first + i, np.int32)})
        cat = {k: np.concatenate([p[k] for p in parts]) for k in REQUIRED_KEYS}
        states = {k: np.concatenate([p["states"][k] for p in parts]) for k in parts[0]["states"]}
        Demonstrations(**cat, states=states, env_name=self.engine.env.name).save(self.out)

    def close(self) -> None:
        """Release the file (what was recorded is on disk already)."""
        self._claim.release()

    # -- the env -----------------------------------------------------------------------------

    def _next_key(self):
        import jax

        self._key, key = jax.random.split(self._key)
        return key

    def reset(self) -> None:
        """A new random start; the current trajectory, not yet saved, is dropped."""
        with self._lock:
            self._new_start()
            self.step_reward = 0.0
            self.message = "new start (the unfinished trajectory was not recorded)"

    def _new_start(self) -> None:
        self._state, self._frame, self._obs = self.engine.reset(self._next_key())
        self._rows: list[tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, float]] = []
        self.time = 0
        self.episode_return = 0.0
        self._path = [self.engine.map_uv(self._state)] if self.engine.kind == "river" else []

    def set_keep_failed(self, keep: bool) -> None:
        with self._lock:
            self.keep_failed = bool(keep)

    def step(self, action: Any) -> None:
        """One env step from `action` (parsed by `parse_action`: ActionError when invalid),
        recorded unless idle; ends and saves or discards the trajectory when it is over."""
        e = self.engine
        act = parse_action(action, e.action_dims, e.branch_names)
        with self._lock:
            before, obs_before = self._state, self._obs
            out = e.step(self._next_key(), before, act)
            idle = bool(np.all(act == e.idle_action))
            self.last_action = np.atleast_1d(act).tolist()
            if not idle:
                self._rows.append((_state_arrays(before), obs_before, act, out["reward"]))
            self._state, self._frame, self._obs = out["state"], out["frame"], out["obs"]
            self.time += 1
            self.step_reward = out["reward"]
            self.episode_return += out["reward"]
            if e.kind == "river":
                self._path = (self._path + [e.map_uv(self._state)])[-PATH_MAX:]
            self.message = "" if not idle else "idle step (not recorded)"
            reason = None
            failed = out["terminated"] and out["event"] in e.failures
            if out["terminated"]:
                reason = e.end_reason(out["event"])
            elif self.time >= e.max_steps:
                reason = f"time limit ({e.max_steps} steps)"
            elif self.traj_len is not None and len(self._rows) >= self.traj_len:
                reason = f"trajectory length reached ({self.traj_len} steps)"
            if reason is not None:
                self._end_trajectory(reason, failed)

    def _end_trajectory(self, reason: str, failed: bool) -> None:
        """Save or discard the finished trajectory, then start the next at a random reset."""
        rows, ret = self._rows, self.episode_return
        self.episodes += 1
        self.last_end, self.last_return = reason, ret
        if not rows:
            note = "nothing recorded (only idle steps)"
        elif failed and not self.keep_failed:
            self.discarded += 1
            note = (
                f"trajectory discarded ({len(rows)} steps, failed; keep failed ones to save them)"
            )
        else:
            self._kept.append(
                {
                    "obs": np.stack([r[1] for r in rows]),
                    "act": np.stack([r[2] for r in rows]),
                    "rew": np.asarray([r[3] for r in rows], np.float32),
                    "done": np.arange(len(rows)) == len(rows) - 1,
                    "states": {k: np.stack([r[0][k] for r in rows]) for k in rows[0][0]},
                }
            )
            try:
                self._save()
            except Exception:
                self._kept.pop()
                raise
            self.recorded += 1
            note = (
                f"trajectory {self.base_trajectories + self.recorded} saved ({len(rows)} "
                f"steps, return {ret:.2f}) to {self.out}"
            )
        self._new_start()
        self.message = f"episode ended: {reason}; {note}"

    # -- what the page shows -----------------------------------------------------------------

    @property
    def recorded_steps(self) -> int:
        """Rows in the file: the base recording's and this session's."""
        base = 0 if self._base is None else self._base.n_steps
        return base + sum(len(t["obs"]) for t in self._kept)

    def snapshot(self) -> dict[str, Any]:
        """The session's state as plain values (JSON-able), with the current frame and grid as
        uint8 arrays under `frame` and `grid` (the server encodes them)."""
        e = self.engine
        with self._lock:
            s = self._state
            visited = int(np.asarray(s.visited).sum())
            view: dict[str, Any] = {
                "env_id": e.env_id,
                "kind": e.kind,
                "time": self.time,
                "max_steps": e.max_steps,
                "step_reward": self.step_reward,
                "episode_return": self.episode_return,
                "visited": visited,
                "n_track": e.n_track,
                "visited_share": visited / e.n_track,
                "traj_steps": len(self._rows),
                "traj_len": self.traj_len,
                "recorded": self.recorded,
                "total_trajectories": self.base_trajectories + self.recorded,
                "recorded_steps": self.recorded_steps,
                "discarded": self.discarded,
                "episodes": self.episodes,
                "keep_failed": self.keep_failed,
                "last_end": self.last_end,
                "last_return": self.last_return,
                "last_action": self.last_action,
                "message": self.message,
                "out": str(self.out),
                "frame": e.frame_image(self._frame),
                "grid": e.grid_image(s),
            }
            if e.kind == "river":
                view["pose"] = {
                    "x": float(s.pos[0]),
                    "z": float(s.pos[1]),
                    "alt": float(s.alt),
                    "yaw": float(s.yaw),
                    "idle": int(s.idle),
                }
                view["path"] = [[round(u, 4), round(v, 4)] for u, v in self._path]
            else:
                view["pose"] = {"row": int(s.pos[0]), "col": int(s.pos[1])}
            return view
