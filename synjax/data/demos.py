"""Demonstration files: the `.npz` format's validating loader (`load_demonstrations`,
`read_npz`), the `Demonstrations` container and `render_observations` from recorded states.

Specification/details: docs/demonstrations.md#demonstration-format-synjaxdata
"""

from __future__ import annotations

import dataclasses
import math
import os
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from synjax.registry import env_row, registered_ids

REQUIRED_KEYS = ("obs", "act", "rew", "done", "episode")
STATE_PREFIX = "state_"  # optional keys `state_<field>`: the env state before each action
ENV_KEY = "env"  # optional: the name of the env the states belong to
# State fields that only label rows (a bank's river): states of these alone render nothing.
LABEL_FIELDS = ("river",)

# shipped human demonstrations (source: files/README), named by `EnvRow.human_demonstrations`
DATA_DIR = Path(__file__).resolve().parent / "files"

__all__ = [
    "human_demonstration_ids",
    "human_demonstrations_path",
    "REQUIRED_KEYS",
    "DemoFormatError",
    "Demonstrations",
    "load_demonstrations",
    "memory_bound",
    "read_npz",
    "render_observations",
    "validate_arrays",
    "validate_states",
]


def human_demonstration_ids() -> list[str]:
    """The env ids whose registry rows ship human demonstrations."""
    return [i for i in registered_ids() if env_row(i).human_demonstrations]


def human_demonstrations_path(env_id: str) -> Path:
    """The shipped human demonstration file of `env_id` (a ValueError where there is none)."""
    name = env_row(env_id).human_demonstrations
    if name is None:
        raise ValueError(
            f"no human demonstrations are shipped for {env_id!r} (only for "
            f"{human_demonstration_ids()}): use the scripted demonstrator (demos='scripted') "
            "or a file of your own (demos=PATH)"
        )
    return DATA_DIR / name


class DemoFormatError(ValueError):
    """A demonstration file (or set of arrays) does not follow the format."""


FLOAT32_MAX = float(np.finfo(np.float32).max)
MEMORY_FRACTION = 8  # a file's arrays may take 1/8 of the memory: validation copies them
_FALLBACK_MEMORY = 16 * 2**30  # where the OS does not tell its physical memory


def physical_memory() -> int:
    """Bytes of physical memory of this machine (`os.sysconf`; 16 GiB where it is unknown)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return _FALLBACK_MEMORY


def memory_bound() -> int:
    """The most bytes the arrays of one `.npz` may take in memory (validation copies them)."""
    return physical_memory() // MEMORY_FRACTION


def _size(n: int) -> str:
    """`n` bytes for a message: '512 B', '3.0 GiB', '9.1 TiB'."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError  # unreachable


def _npy_header(f: Any) -> tuple[tuple[int, ...], np.dtype]:
    """`(shape, dtype)` from the `.npy` header (format 1.0 or 2.0, as `np.savez` writes) at the
    start of the open member `f`, reading nothing past it."""
    version = np.lib.format.read_magic(f)
    fmt = np.lib.format
    readers = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}
    if version not in readers:
        raise ValueError(f".npy format version {version[0]}.{version[1]}, expected 1.0 or 2.0")
    shape, _, dtype = readers[version](f)
    return tuple(int(d) for d in shape), dtype


# what a damaged archive raises (RuntimeError: encrypted; NotImplementedError: compression)
_READ_ERRORS = (
    OSError,
    ValueError,
    EOFError,
    RuntimeError,
    NotImplementedError,
    zipfile.BadZipFile,
    zlib.error,
)


class _Refused(Exception):
    """A file `read_npz` refuses; the message without the file's name."""


def read_npz(
    path: str | os.PathLike,
    source: str,
    keep: Callable[[str], bool] | None = None,
    *,
    required: Sequence[str] = (),
    max_bytes: int | None = None,
    error: type[ValueError] = DemoFormatError,
) -> dict[str, np.ndarray]:
    """The arrays of the `.npz` at `path` whose keys `keep` accepts (default all), read only
    after every one's `.npy` header passed (no pickles; at most `max_bytes`, default
    `memory_bound()`, at >= 4 bytes an element; data size as in the zip directory), so that a
    refused file (an `error` starting with `source`) decompresses and allocates nothing."""
    bound = memory_bound() if max_bytes is None else int(max_bytes)
    of_machine = f" (1/{MEMORY_FRACTION} of this machine's {_size(physical_memory())})"
    limit = f"{_size(bound)}{of_machine if max_bytes is None else ''}"
    key = None
    try:
        with zipfile.ZipFile(path) as zf:
            infos = [i for i in zf.infolist() if i.filename.endswith(".npy")]
            members = {i.filename[: -len(".npy")]: i for i in infos}
            missing = [k for k in required if k not in members]
            if missing:
                raise _Refused(
                    f"missing key {missing[0]!r}; found keys {sorted(members)}, "
                    f"required {list(required)}"
                )
            chosen = {k: i for k, i in members.items() if keep is None or keep(k)}
            total = 0
            for key, info in chosen.items():
                with zf.open(info) as f:
                    shape, dtype = _npy_header(f)
                    offset = f.tell()
                if dtype.hasobject:
                    raise _Refused(
                        f"{key!r} holds Python objects (dtype {dtype}), which are never "
                        "unpickled: expected a numeric array"
                    )
                count = math.prod(shape)
                held = count * max(dtype.itemsize, 4)
                total += held
                if total > bound:
                    before = f" ({_size(total)} with the arrays before it)" if total > held else ""
                    raise _Refused(
                        f"{key!r} declares shape {shape} of {dtype}, {_size(held)} in memory"
                        f"{before}, above the bound of {limit} for one file: refused before "
                        "reading it"
                    )
                if info.file_size != offset + count * dtype.itemsize:
                    raise _Refused(
                        f"{key!r} declares shape {shape} of {dtype} ({_size(count * dtype.itemsize)}) "
                        f"but the zip directory gives it {_size(max(info.file_size - offset, 0))} of "
                        "data: a damaged or forged file, refused before decompressing it"
                    )
            arrays = {}
            for key, info in chosen.items():
                with zf.open(info) as f:
                    arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
    except _Refused as e:
        raise error(f"{source}: {e}") from None
    except _READ_ERRORS as e:
        where = "" if key is None else f" {key!r}"
        raise error(f"{source}: cannot read{where} as an .npz of .npy arrays ({e})") from e
    return arrays


def _first_bad_row(mask: np.ndarray) -> int:
    """Index of the first row where `mask` (shape (T,) or (T, ...)) is True."""
    rows = mask.reshape(len(mask), -1).any(axis=1)
    return int(np.flatnonzero(rows)[0])


def validate_arrays(
    arrays: dict[str, np.ndarray],
    source: str = "<arrays>",
    obs_dim: int | None = None,
    action_dims: Sequence[int] | None = None,
) -> dict[str, np.ndarray]:
    """The arrays in the in-memory dtypes, after checking them against the format (else a
    `DemoFormatError` naming `source` and the first problem)."""

    def fail(msg: str) -> DemoFormatError:
        return DemoFormatError(f"{source}: {msg}")

    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        raise fail(
            f"missing key {missing[0]!r}"
            + (f" (also {missing[1:]})" if len(missing) > 1 else "")
            + f"; required keys are {list(REQUIRED_KEYS)}"
        )
    a = {k: np.asarray(arrays[k]) for k in REQUIRED_KEYS}

    def numeric(x: np.ndarray) -> bool:
        return x.dtype.kind in "biuf"

    if not numeric(a["obs"]):
        raise fail(f"'obs' must be numeric (int, bool or float), got dtype {a['obs'].dtype}")
    if a["act"].dtype.kind not in "iu":
        raise fail(f"'act' must be an integer array, got dtype {a['act'].dtype}")
    if not numeric(a["rew"]):
        raise fail(f"'rew' must be numeric, got dtype {a['rew'].dtype}")
    if a["done"].dtype.kind not in "biu":
        raise fail(f"'done' must be 0/1 integers or bool, got dtype {a['done'].dtype}")
    if a["episode"].dtype.kind not in "iu":
        raise fail(f"'episode' must be an integer array, got dtype {a['episode'].dtype}")

    obs = a["obs"]
    if obs.ndim != 2:
        raise fail(f"'obs' must be 2-D (T, obs_dim), got shape {obs.shape}")
    n = obs.shape[0]
    if n == 0:
        raise fail("no rows (T = 0)")
    if obs_dim is not None and obs.shape[1] != obs_dim:
        raise fail(f"'obs' has shape {obs.shape}, expected obs_dim {obs_dim} (T, {obs_dim})")
    for k in ("rew", "done", "episode"):
        if a[k].shape != (n,):
            raise fail(f"{k!r} has shape {a[k].shape}, expected ({n},) to match 'obs' rows")
    act = a["act"]
    if act.ndim not in (1, 2) or act.shape[0] != n:
        raise fail(f"'act' has shape {act.shape}, expected ({n},) or ({n}, k) to match 'obs'")

    if obs.dtype.kind == "f" and not np.isfinite(obs).all():
        raise fail(f"'obs' has a non-finite value at row {_first_bad_row(~np.isfinite(obs))}")
    if a["rew"].dtype.kind == "f" and not np.isfinite(a["rew"]).all():
        raise fail(f"'rew' has a non-finite value at row {_first_bad_row(~np.isfinite(a['rew']))}")
    for k in ("obs", "rew"):  # float64 values beyond float32's range would become inf
        x = a[k]
        if x.dtype.kind == "f" and x.dtype.itemsize > 4:
            beyond = np.abs(x) > FLOAT32_MAX
            if beyond.any():
                row = _first_bad_row(beyond)
                v = x[row][np.argmax(beyond[row])] if x.ndim == 2 else x[row]
                raise fail(
                    f"{k!r} has value {float(v):.3g} at row {row}, beyond the range of "
                    f"float32 (±{FLOAT32_MAX:.3g}), in which it is held"
                )
    if act.min() < 0:
        row = _first_bad_row(act < 0)
        raise fail(f"'act' has negative value {act[row].tolist()} at row {row}")
    if action_dims is not None:
        dims = np.asarray(tuple(int(d) for d in action_dims), dtype=np.int64)
        k = 1 if act.ndim == 1 else act.shape[1]
        if len(dims) != k:
            raise fail(
                f"'act' has {k} branch(es) (shape {act.shape}) but action_dims "
                f"{tuple(dims.tolist())} has {len(dims)}"
            )
        act2 = act.reshape(n, k)
        bad = act2 >= dims[None, :]
        if bad.any():
            row, branch = (int(v) for v in np.argwhere(bad)[0])
            where = f"at row {row}" + (f", branch {branch}" if act.ndim == 2 else "")
            raise fail(
                f"'act' has value {int(act2[row, branch])} {where}, "
                f"expected 0..{int(dims[branch]) - 1}"
            )
    done = a["done"].astype(np.int64)
    if not np.isin(done, (0, 1)).all():
        row = _first_bad_row(~np.isin(done, (0, 1)))
        raise fail(f"'done' has value {int(done[row])} at row {row}, expected 0 or 1")
    ep = a["episode"].astype(np.int64)
    dec = np.flatnonzero(np.diff(ep) < 0)
    if dec.size:
        row = int(dec[0]) + 1
        raise fail(
            f"'episode' decreases at row {row} ({int(ep[row - 1])} -> {int(ep[row])}): "
            "episode indices must be non-decreasing, each episode's rows contiguous"
        )
    last_of_episode = np.append(ep[1:] != ep[:-1], True)
    ended_early = np.flatnonzero((done == 1) & ~last_of_episode)
    if ended_early.size:
        row = int(ended_early[0])
        raise fail(
            f"'done' is 1 at row {row} but episode {int(ep[row])} continues at row {row + 1}: "
            "done must be 1 only on an episode's last row"
        )
    not_ended = np.flatnonzero(last_of_episode & (done == 0))
    if not_ended.size:
        row = int(not_ended[0])
        what = "the file's final row" if row == n - 1 else f"row {row}"
        raise fail(
            f"episode {int(ep[row])} ends at {what} without done=1 "
            "(every episode's last row, including the file's last, must have done=1)"
        )

    return {
        "obs": obs.astype(np.float32),
        "act": act.astype(np.int32),
        "rew": a["rew"].astype(np.float32),
        "done": done.astype(bool),
        "episode": ep.astype(np.int32),
    }


def validate_states(
    states: dict[str, np.ndarray], n_rows: int, source: str = "<arrays>"
) -> dict[str, np.ndarray]:
    """Recorded env states (field name -> (T, ...) array) as arrays, after checking them (else a
    `DemoFormatError` naming `source` and the first bad field)."""
    if not states:
        raise DemoFormatError(f"{source}: no state fields ({STATE_PREFIX}<field> keys)")
    out = {}
    for name, value in states.items():
        key = f"{STATE_PREFIX}{name}"
        a = np.asarray(value)
        if not name.isidentifier():
            raise DemoFormatError(f"{source}: {key!r}: the field name must be an identifier")
        if a.dtype.kind not in "biuf":
            raise DemoFormatError(f"{source}: {key!r} must be numeric or bool, got dtype {a.dtype}")
        if a.ndim == 0 or a.shape[0] != n_rows:
            raise DemoFormatError(
                f"{source}: {key!r} has shape {a.shape}, expected ({n_rows}, ...): one row per "
                "step, as 'obs'"
            )
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            row = _first_bad_row(~np.isfinite(a))
            raise DemoFormatError(f"{source}: {key!r} has a non-finite value at row {row}")
        out[name] = a
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """Validated, read-only demonstration steps: obs float32 (T, obs_dim), act int32 (T,) or
    (T, k), rew float32 (T,), done bool (T,), episode int32 (T,); `states` None or field name ->
    (T, ...) array, the env state before each action; `env_name` None or the states' env.
    Construction validates and converts the arrays (`DemoFormatError`)."""

    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    done: np.ndarray
    episode: np.ndarray
    states: dict[str, np.ndarray] | None = None
    env_name: str | None = None

    def __post_init__(self) -> None:
        checked = validate_arrays({k: getattr(self, k) for k in REQUIRED_KEYS}, "<Demonstrations>")
        for k, v in checked.items():
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        if self.states is not None:
            states = validate_states(self.states, len(self.obs), "<Demonstrations>")
            for v in states.values():
                v.setflags(write=False)
            object.__setattr__(self, "states", states)
        if self.env_name is not None:
            object.__setattr__(self, "env_name", str(self.env_name))

    def records_states(self) -> bool:
        """Whether `states` holds env state fields to render observations from, not only
        `LABEL_FIELDS` (the scripted bank demonstrator's `river`)."""
        return self.states is not None and bool(set(self.states) - set(LABEL_FIELDS))

    @property
    def n_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def n_episodes(self) -> int:
        return int(self.done.sum())

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    def episode_ids(self) -> np.ndarray:
        """int64 (T,): 0-based position of each row's episode in the file (0 .. n_episodes-1)."""
        starts = np.concatenate([[0], self.done[:-1].astype(np.int64)])
        return np.cumsum(starts)

    def episode_returns(self) -> np.ndarray:
        """float64 (n_episodes,): the undiscounted return of each episode, in file order."""
        return np.bincount(self.episode_ids(), weights=self.rew.astype(np.float64))

    def episode_lengths(self) -> np.ndarray:
        """int64 (n_episodes,): the number of steps of each episode, in file order."""
        return np.bincount(self.episode_ids())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the file format (compressed `.npz`; obs int8 where its values are small
        integers) to exactly `path`, atomically, and return it."""
        path = Path(path)
        obs = self.obs
        if np.array_equal(obs, np.round(obs)) and obs.min() >= -128 and obs.max() <= 127:
            obs = obs.astype(np.int8)
        arrays = {
            "obs": obs,
            "act": self.act.astype(np.int64),
            "rew": self.rew.astype(np.float32),
            "done": self.done.astype(np.int8),
            "episode": self.episode.astype(np.int32),
        }
        for name, value in (self.states or {}).items():
            arrays[f"{STATE_PREFIX}{name}"] = value
        if self.env_name is not None:
            arrays[ENV_KEY] = np.asarray(self.env_name)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a name
                np.savez_compressed(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path


def load_demonstrations(
    path: str | os.PathLike,
    obs_dim: int | None = None,
    action_dims: Sequence[int] | None = None,
    *,
    max_bytes: int | None = None,
) -> Demonstrations:
    """Read and validate a demonstration `.npz` (a `DemoFormatError` naming the file and the
    problem). Given, `obs_dim` is the observation width (25 for CliffCircular) and
    `action_dims` the choices per action branch (`(5,)`, or `(3, 3)` for act (T, 2));
    `max_bytes` as for `read_npz`."""
    source = str(path)
    p = Path(path)
    if not p.is_file():
        raise DemoFormatError(f"{source}: no such file")
    if not zipfile.is_zipfile(p):  # np.load would guess a pickle and suggest allowing it
        with open(p, "rb") as f:
            head = f.read(8)
        kind = (
            "a single .npy array" if head.startswith(b"\x93NUMPY") else f"it starts with {head!r}"
        )
        raise DemoFormatError(
            f"{source}: not an .npz archive (a zip of .npy arrays, as np.savez writes): {kind}"
        )
    wanted = lambda k: k in REQUIRED_KEYS or k.startswith(STATE_PREFIX) or k == ENV_KEY  # noqa: E731
    z = read_npz(p, source, wanted, required=REQUIRED_KEYS, max_bytes=max_bytes)
    arrays = {k: z[k] for k in REQUIRED_KEYS}
    states = {k[len(STATE_PREFIX) :]: v for k, v in z.items() if k.startswith(STATE_PREFIX)}
    env_name = z.get(ENV_KEY)
    checked = validate_arrays(arrays, source, obs_dim=obs_dim, action_dims=action_dims)
    if env_name is not None and (env_name.ndim != 0 or env_name.dtype.kind != "U"):
        raise DemoFormatError(
            f"{source}: {ENV_KEY!r} must be a single string, got dtype "
            f"{env_name.dtype} shape {env_name.shape}"
        )
    return Demonstrations(
        **checked,
        states=validate_states(states, len(checked["obs"]), source) if states else None,
        env_name=None if env_name is None else str(env_name),
    )


def render_observations(
    demos: Demonstrations,
    env: Any,
    env_params: Any,
    source: str = "<demonstrations>",
    chunk: int = 256,
) -> np.ndarray:
    """The observations of `demos.states` in `env`'s observation mode: float32 (T, *obs_shape),
    by `jit(vmap(env.get_obs))` over `chunk` rows at a time (the last padded: one program).
    States of another env (name, or a field's shape: another river) are refused with a
    `DemoFormatError` naming `source`."""
    import jax
    import jax.numpy as jnp

    if demos.states is None:
        raise DemoFormatError(
            f"{source}: no recorded states ({STATE_PREFIX}<field> keys) to render observations from"
        )
    inner = getattr(env, "inner", None)  # a wrapper's env (LatentObsEnv), whose states these are
    names = {getattr(env, "name", None), getattr(inner, "name", None)}
    if demos.env_name is not None and demos.env_name not in names:
        raise DemoFormatError(
            f"{source}: its states were recorded on {demos.env_name!r}, not on this run's env "
            f"{getattr(env, 'name', type(env).__name__)!r}"
        )
    template = jax.eval_shape(lambda k: env.reset_env(k, env_params)[1], jax.random.PRNGKey(0))
    # A field None in the env's states (River's `look`, in the canonical look) is not recorded.
    fields = [f.name for f in dataclasses.fields(template) if getattr(template, f.name) is not None]
    missing = [f for f in fields if f not in demos.states]
    if missing:
        raise DemoFormatError(
            f"{source}: state field(s) {missing} missing ({STATE_PREFIX}{missing[0]} ...); this "
            f"env's state has {fields}"
        )
    columns = {}
    for f in fields:
        want = tuple(getattr(template, f).shape)
        got = tuple(demos.states[f].shape[1:])
        if got != want:
            raise DemoFormatError(
                f"{source}: {STATE_PREFIX}{f} has shape {got} per row, this env's state has "
                f"{want} (recorded on another env or river?)"
            )
        columns[f] = np.asarray(demos.states[f], getattr(template, f).dtype)
    n = demos.n_steps
    chunk = max(1, min(int(chunk), n))
    observe = jax.jit(jax.vmap(env.get_obs, in_axes=(0, None)))  # the params: no constants
    out = []
    for start in range(0, n, chunk):
        rows = {f: c[start : start + chunk] for f, c in columns.items()}
        k = len(next(iter(rows.values())))
        rows = {f: np.concatenate([c, np.repeat(c[-1:], chunk - k, 0)]) for f, c in rows.items()}
        state = type(template)(**{f: jnp.asarray(c) for f, c in rows.items()})
        out.append(np.asarray(observe(state, env_params), np.float32)[:k])
    return np.concatenate(out)
