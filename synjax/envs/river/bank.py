"""A bank of generated rivers in one env: `synjax.make("River-procgen-v0", n_rivers=N, ...)`.

The rivers' tables and camera frames stacked and padded, their rasters end to end, all in the
env params; a step runs the single-river code on its river's row, so each river steps exactly
as it does alone. Spec: docs/environments.md ("A bank of generated rivers").
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import re
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import spaces
from tqdm import tqdm

from synjax.envs.river import generate
from synjax.envs.river.env import (
    EnvParams,
    EnvState,
    RiverEnv,
    RiverSpaces,
    RiverTables,
    _check_cover_size,
    river_params,
    river_tables,
)
from synjax.envs.river.generate import GeneratorConfig
from synjax.envs.river.render import (
    CAMERA_METHODS,
    Renderer,
    WorldFrame,
    WorldRasters,
    raster_cells,
)
from synjax.envs.river.render import world_rasters as world_rasters_of
from synjax.envs.river.world import build_world, check_world_size, world_shape
from synjax.envs.state_obs import StateObsEnv

# The fixed split: training rivers from seed 0, the 100 test rivers from seed 1,000,000.
TRAIN_SEED0 = 0
TEST_SEED0 = 1_000_000
N_TEST_RIVERS = 100
DEFAULT_RIVERS = 16  # a training bank's size unless n_rivers says
SPLITS = ("train", "test")
BANK_FORMAT = 1  # the cache files' layout
FAR = 1e15  # padding points: farther than any river point (their squared distance is finite)
NO_EDGE = 1e30  # padding edges' z: they straddle no point's z
NO_BOX_Y = 1e9  # padding boxes' height: no drone is ever within it
RASTER_BYTES_PER_CELL = 12  # height float32, height pairs and colour uint32
SIZE_SAMPLE = 8  # rivers whose sizes estimate a bank's before it is built
BANK_OPTIONS = (
    "n_rivers, river_seed, split, generator, world_res, world_seed, camera, img_size, "
    "cache_dir, progress, randomize"
)
CODE_FILES = ("geometry.py", "generate.py", "world.py", "env.py", "render.py", "bank.py")
CACHE_LIMIT_VAR = "SYNJAX_RIVER_CACHE_GB"  # the cache's size bound in GB (0: none)
CACHE_LIMIT_GB = 10.0
ENTRY_NAME = re.compile(r"[0-9a-f]{32}\.(rules|worlds)\.npz")  # the files the cache writes


@struct.dataclass
class RiverBank:
    """The rivers of a bank. `rules`: their `RiverTables`, each field with a leading river
    axis (padded along the others); `frame`: their camera `WorldFrame`s likewise; `height`,
    `height_pairs`, `colour`: every world's flat rasters end to end (`WorldFrame.base` says
    where each starts). An `obs_mode="state"` bank has no rasters (None)."""

    rules: RiverTables
    frame: WorldFrame | None = None
    height: jax.Array | None = None
    height_pairs: jax.Array | None = None
    colour: jax.Array | None = None

    @property
    def n_rivers(self) -> int:
        return int(np.shape(self.rules.n_segments)[0])


@struct.dataclass
class BankParams(EnvParams):
    """`EnvParams` with the bank (traced: one compiled step serves any bank of these sizes)."""

    bank: RiverBank | None = None


@struct.dataclass
class BankState(EnvState):
    """An episode of a bank: `EnvState` and `river`, the index of the river it flies."""

    river: jax.Array = 0


class RiverBankEnv(RiverSpaces, StateObsEnv):
    """A River env over a bank of rivers (module docstring); its params are `BankParams`.

    Args:
        names: the rivers' names (`River.name`), in bank order.
        seeds: their seeds.
        state_low, state_high: the `state` observation's bounds over every river.
        visited_len: the largest river's N (the length of `state.visited`).
        world_res, world_seed, camera: as `RiverEnv`'s.
        axis_groups: the camera's box slots that share their axis (`axis_groups`).
    """

    def __init__(
        self,
        names: tuple[str, ...],
        seeds: tuple[int, ...],
        state_low: np.ndarray,
        state_high: np.ndarray,
        visited_len: int,
        world_res: float = 0.5,
        world_seed: int = 0,
        camera: str = "profiles",
        axis_groups: tuple[int, ...] | None = None,
    ):
        super().__init__()
        if camera not in CAMERA_METHODS:
            raise ValueError(f"camera must be one of {CAMERA_METHODS}, got {camera!r}")
        self.names, self.seeds = tuple(names), tuple(int(s) for s in seeds)
        self.n_rivers = len(self.names)
        self._state_low, self._state_high = state_low, state_high
        self._visited_len = int(visited_len)
        self.world_res, self.world_seed, self.camera = float(world_res), int(world_seed), camera
        self.axis_groups = axis_groups

    # -- one river of the bank ----------------------------------------------------------------

    def river_env(self, state: EnvState, params: BankParams | None) -> RiverEnv:
        """The `RiverEnv` of `state`'s river: its row of the bank's tables (traced), the rules
        and camera of `RiverEnv` unchanged."""
        return self._river(_bank_of(params), state.river)

    def _river(self, bank: RiverBank, index: jax.Array) -> RiverEnv:
        tables = jax.tree.map(lambda a: a[index], bank.rules)
        renderer = None
        if bank.frame is not None:
            rasters = WorldRasters(
                height=bank.height,
                height_pairs=bank.height_pairs,
                colour=bank.colour,
                frame=jax.tree.map(lambda a: a[index], bank.frame),
            )
            renderer = Renderer(
                None,
                method=self.camera,
                rasters=rasters,
                res=self.world_res,
                axis_groups=self.axis_groups,
            )
        return RiverEnv.over_tables(tables, renderer, self.camera, self.world_res, self.world_seed)

    # -- gymnax interface ---------------------------------------------------------------------

    @property
    def default_params(self) -> BankParams:
        return BankParams()

    @property
    def name(self) -> str:
        return f"RiverBank[{self.n_rivers} rivers, seeds {self.seeds[0]}-{self.seeds[-1]}]"

    def state_space(self, params: BankParams) -> spaces.Dict:
        fields = super().state_space(params).spaces
        return spaces.Dict({**fields, "river": spaces.Discrete(self.n_rivers)})

    def transition(self, key, state, action, params):
        return self.river_env(state, params).transition(key, state, action, params)

    def reset_state(self, key: jax.Array, params: BankParams | None = None) -> BankState:
        """A start state on a river drawn uniformly (the key's first split draws it, the second
        starts it as `reset_to_river` does)."""
        k_river, k_start = jax.random.split(key)
        river = pick_river(k_river, _bank_of(params).n_rivers)
        return self.reset_state_to_river(k_start, params, river)

    def reset_state_to_river(
        self, key: jax.Array, params: BankParams, river: int | jax.Array
    ) -> BankState:
        """A start state on river `river` (its index in the bank, traced or not): the start
        `RiverEnv.reset_state(key)` gives on that river alone."""
        river = jnp.asarray(river, jnp.int32)
        start = self._river(_bank_of(params), river).reset_state(key, params)
        return BankState(**{f.name: getattr(start, f.name) for f in _STATE_FIELDS}, river=river)

    def reset_to_river(
        self, key: jax.Array, params: BankParams, river: int | jax.Array
    ) -> tuple[jax.Array, BankState]:
        """`(obs, state)` of a start on river `river` (for evaluation on a chosen river)."""
        state = self.reset_state_to_river(key, params, river)
        return self.get_obs(state, params), state

    def get_obs(self, state: BankState, params: BankParams | None = None, key=None):
        return self.river_env(state, params).get_obs(state, params)

    def is_terminated(self, state: BankState, params: BankParams) -> jax.Array:
        return self.river_env(state, params).is_terminated(state, params)

    # -- conveniences -------------------------------------------------------------------------

    def render(self, state: BankState, params: BankParams) -> jax.Array:
        """The camera image of one state, uint8 (H, W, 3)."""
        return self.river_env(state, params).render(state, params)

    def state_vector(self, state: BankState, params: BankParams) -> jax.Array:
        """The `state` observation of one state."""
        return self.river_env(state, params).state_vector(state)

    def make_state(self, params: BankParams, river: int, x, z, alt, yaw, **kwargs) -> BankState:
        """A hand-made state on river `river` (`RiverEnv.make_state`'s arguments)."""
        start = self._river(_bank_of(params), jnp.int32(river)).make_state(x, z, alt, yaw, **kwargs)
        fields = {f.name: getattr(start, f.name) for f in _STATE_FIELDS}
        return BankState(**fields, river=jnp.asarray(river, jnp.int32))


_STATE_FIELDS = dataclasses.fields(EnvState)


def pick_river(key: jax.Array, n_rivers: int) -> jax.Array:
    """A river index drawn uniformly from 0 .. n_rivers - 1 (a reset's draw)."""
    return jax.random.randint(key, (), 0, n_rivers)


def _bank_of(params: Any) -> RiverBank:
    """The bank in `params` (a `BankParams`, or a wrapper's params around one)."""
    seen = 0
    while params is not None and not isinstance(params, BankParams) and seen < 8:
        params = getattr(params, "inner", None) or getattr(params, "env_params", None)
        seen += 1
    if params is None or getattr(params, "bank", None) is None:
        raise ValueError(
            "a river bank's step needs its params (BankParams with the bank): pass the params "
            "synjax.make returned, e.g. follower_action(env, state, params=params)"
        )
    return params.bank


# ---------------------------------------------------------------------------------------------
# Stacking


def _pad_to(a: np.ndarray, shape: tuple[int, ...], value) -> np.ndarray:
    out = np.full(shape, value, dtype=a.dtype)
    out[tuple(slice(0, n) for n in a.shape)] = a
    return out


def stack_rules(tables: list[RiverTables]) -> RiverTables:
    """Rivers' `RiverTables` stacked along a new leading axis, each padded to the largest
    (points far away, edges that straddle nothing, boxes no drone reaches, as piers)."""
    n_max = max(t.n_segments for t in tables)
    nb_max = max(t.bands.shape[0] for t in tables)
    m_max = max(t.bands.shape[1] for t in tables)
    c_max = max(t.cells.shape[0] for t in tables)
    b_max = max(t.boxes.shape[0] for t in tables)
    no_edge = np.array([0.0, NO_EDGE, 0.0, NO_EDGE], np.float32)
    pier_pad = np.zeros(10, np.float32)
    pier_pad[[6, 9]] = 1.0  # a unit axis; kind 1 (a pier, so never a deck)

    def rows(name, pad, shape=None):
        out = []
        for t in tables:
            a = np.asarray(getattr(t, name))
            full = (n_max + 1,) + a.shape[1:] if shape is None else shape
            padded = np.empty(full, a.dtype)
            padded[...] = pad
            padded[tuple(slice(0, n) for n in a.shape)] = a
            out.append(padded)
        return np.stack(out)

    def scalars(name, dtype):
        return np.array([getattr(t, name) for t in tables], dtype)

    return RiverTables(
        n_segments=scalars("n_segments", np.int32),
        p_xz=rows("p_xz", FAR),
        t_xz=rows("t_xz", np.array([0.0, 1.0], np.float32)),
        t_yaw=rows("t_yaw", 0.0),
        n_xz=rows("n_xz", np.array([1.0, 0.0], np.float32)),
        widths=rows("widths", 1.0),
        bridge_gap=rows("bridge_gap", 1.0),
        y_water=scalars("y_water", np.float32),
        band_z0=scalars("band_z0", np.float32),
        n_bands=scalars("n_bands", np.int32),
        bands=rows("bands", no_edge, (nb_max, m_max, 4)),
        cells=rows("cells", 0.0, (c_max, 2)),
        n_cells=scalars("n_cells", np.int32),
        boxes=rows("boxes", pier_pad, (b_max, 10)),
        box_rel_y=rows("box_rel_y", NO_BOX_Y, (b_max,)),
        lookahead=np.stack([t.lookahead for t in tables]).astype(np.int32),
        follow_step=scalars("follow_step", np.int32),
        seg_mean=scalars("seg_mean", np.float32),
        needs_care=scalars("needs_care", bool),
        state_low=np.stack([t.state_low for t in tables]),
        state_high=np.stack([t.state_high for t in tables]),
    )


def axis_groups(boxes: np.ndarray, valid: np.ndarray) -> tuple[int, ...]:
    """For each box slot of stacked frames (`boxes` (R, B, 10), `valid` (R, B)), the first
    slot whose axis (ux, uz) is bit for bit its own on every river where it is real (and real
    there too): the camera computes the reciprocals along an axis once for a group (a bridge's
    deck and piers share one)."""
    groups = []
    for k in range(boxes.shape[1]):
        for j in range(k + 1):
            on = valid[:, k]
            same = (boxes[on, j, 6:8] == boxes[on, k, 6:8]).all() and valid[on, j].all()
            if same:
                groups.append(j)
                break
    return tuple(groups)


def stack_frames(frames: list[WorldFrame], cells: list[int]) -> WorldFrame:
    """Worlds' camera frames stacked (boxes padded with invalid ones), each world's `base`
    the first of its `cells` in rasters laid end to end."""
    b_max = max(np.shape(f.boxes)[0] for f in frames)
    base = np.concatenate([[0], np.cumsum(cells)[:-1]])
    if base[-1] + cells[-1] > np.iinfo(np.int32).max:
        raise ValueError(
            f"the bank's worlds have {base[-1] + cells[-1]} raster cells together, over the "
            f"{np.iinfo(np.int32).max} an int32 index reaches: use fewer rivers"
        )

    def scalars(name):
        return np.array([getattr(f, name) for f in frames], np.float32)

    return WorldFrame(
        base=base.astype(np.int32),
        stride=np.array([f.stride for f in frames], np.int32),
        x0=scalars("x0"),
        z0=scalars("z0"),
        gx_max=scalars("gx_max"),
        gz_max=scalars("gz_max"),
        h_low=scalars("h_low"),
        h_step=scalars("h_step"),
        h_max=scalars("h_max"),
        y_water=scalars("y_water"),
        boxes=np.stack([_pad_to(f.boxes, (b_max, 10), 0.0) for f in frames]),
        box_rgb=np.stack([_pad_to(f.box_rgb, (b_max, 3), 0.0) for f in frames]),
        box_valid=np.stack([_pad_to(f.box_valid, (b_max,), False) for f in frames]),
    )


# ---------------------------------------------------------------------------------------------
# Seeds, sizes and memory


def bank_seeds(n_rivers: int, river_seed: int | None, split: str) -> tuple[int, int]:
    """`(first seed, count)` of a bank, checked against the fixed split: training banks lie in
    seeds 0 .. 999,999, test banks in the 100 seeds from 1,000,000."""
    if split not in SPLITS:
        raise ValueError(f"split = {split!r}: expected one of {SPLITS}")
    for name, value in (("n_rivers", n_rivers), ("river_seed", river_seed)):
        if value is not None and (
            not isinstance(value, int | np.integer) or isinstance(value, bool)
        ):
            raise ValueError(f"{name} = {value!r}: expected an int")
    lo, hi = (
        (TRAIN_SEED0, TEST_SEED0)
        if split == "train"
        else (
            TEST_SEED0,
            TEST_SEED0 + N_TEST_RIVERS,
        )
    )
    seed = lo if river_seed is None else int(river_seed)
    if n_rivers < 1:
        raise ValueError(f"n_rivers = {n_rivers}: expected at least 1")
    if not (lo <= seed and seed + n_rivers <= hi):
        raise ValueError(
            f"split {split!r}: river_seed = {seed} and n_rivers = {n_rivers} give seeds {seed} to "
            f"{seed + n_rivers - 1}, outside the {split} rivers' seeds {lo} to {hi - 1} (training "
            f"rivers: seeds {TRAIN_SEED0} to {TEST_SEED0 - 1}; test rivers: split='test', seeds "
            f"{TEST_SEED0} to {TEST_SEED0 + N_TEST_RIVERS - 1})"
        )
    return seed, int(n_rivers)


def available_memory() -> int:
    """Bytes of memory available here (Linux `MemAvailable`, else the free physical pages)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _rules_bytes(t: RiverTables) -> int:
    return sum(np.asarray(a).nbytes for a in jax.tree.leaves(t))


def check_bank_memory(
    n_rivers: int, cells: list[int], rule_bytes: list[int], rasters: bool, estimated: bool
) -> int:
    """The bank's bytes (rasters and tables, from `cells` and `rule_bytes` of some rivers,
    scaled to `n_rivers`); a `MemoryError` naming the sizes when it (half again for the
    loading copy of a raster) exceeds the memory available here."""
    scale = n_rivers / len(cells)
    raster = int(sum(cells) * scale * RASTER_BYTES_PER_CELL) if rasters else 0
    tables = int(max(rule_bytes) * n_rivers)  # padded to the largest
    need = raster + tables
    avail = available_memory()
    if need * 1.5 > avail:
        how = f"estimated from the first {len(cells)} rivers" if estimated else "as built"
        raise MemoryError(
            f"a bank of {n_rivers} rivers needs about {need / 2**30:.2f} GiB ({how}: world "
            f"rasters {raster / 2**30:.2f} GiB, {sum(cells) * scale / n_rivers:,.0f} cells a "
            f"river x {RASTER_BYTES_PER_CELL} bytes; tables {tables / 2**30:.2f} GiB) and "
            f"half again while loading, over the {avail / 2**30:.2f} GiB of memory available "
            "here: use fewer rivers, a coarser world_res, or obs_mode='state' (no rasters)"
        )
    return need


# ---------------------------------------------------------------------------------------------
# The disk cache


def cache_root() -> Path:
    """`$XDG_CACHE_HOME/synjax/rivers` (default `~/.cache/synjax/rivers`)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "synjax" / "rivers"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 of the sources that make a bank's contents (any edit rebuilds the cache)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in CODE_FILES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes())
    return h.hexdigest()


def cache_key(kind: str, **content: Any) -> str:
    """A digest of what a cache file holds (`kind`, the configuration, the code)."""
    blob = json.dumps(
        {"kind": kind, "format": BANK_FORMAT, "code": code_digest(), **content},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def cache_limit_bytes() -> int | None:
    """The cache's size bound from `$SYNJAX_RIVER_CACHE_GB` (default `CACHE_LIMIT_GB`; 0: no
    bound); a ValueError naming a value that is not a number >= 0."""
    raw = os.environ.get(CACHE_LIMIT_VAR, str(CACHE_LIMIT_GB))
    try:
        gb = float(raw)
    except ValueError:
        gb = -1.0
    if not np.isfinite(gb) or gb < 0:
        raise ValueError(f"{CACHE_LIMIT_VAR}={raw!r}: expected a number of GB >= 0 (0: no bound)")
    return None if gb == 0 else int(gb * 1e9)


def prune_cache(root: Path, keep: tuple[Path, ...], limit: int | None) -> list[Path]:
    """Remove the least recently used cache files in `root` (by modification time: a load
    touches its files) until those left total at most `limit` bytes; returns the removed.
    Only files named as the cache names its own (`ENTRY_NAME`) are counted or removed, and
    never those in `keep` (the entries just written or loaded)."""
    if limit is None or not root.is_dir():
        return []
    entries = []
    for path in root.iterdir():
        if ENTRY_NAME.fullmatch(path.name) and path.is_file():
            stat = path.stat()
            entries.append((stat.st_mtime, stat.st_size, path))
    total = sum(size for _, size, _ in entries)
    kept = {Path(p).resolve() for p in keep}
    removed = []
    for _, size, path in sorted(entries):
        if total <= limit:
            break
        if path.resolve() in kept:
            continue
        try:
            path.unlink()
        except FileNotFoundError:  # another process pruned it first
            pass
        total -= size
        removed.append(path)
    if removed:
        warnings.warn(
            f"river bank cache {root}: removed the {len(removed)} least recently used file(s) "
            f"to stay within {limit / 1e9:g} GB (${CACHE_LIMIT_VAR})",
            stacklevel=3,
        )
    return removed


def _touch(path: Path) -> None:
    """Mark a cache file used now (`prune_cache` removes the least recently used first)."""
    try:
        os.utime(path)
    except OSError:  # a read-only cache: it is still read, only never pruned by use
        pass


def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    return {
        f"{prefix}/{f.name}": np.asarray(getattr(tree, f.name)) for f in dataclasses.fields(tree)
    }


def _unflatten(cls, prefix: str, arrays: dict[str, np.ndarray]):
    return cls(**{f.name: arrays[f"{prefix}/{f.name}"] for f in dataclasses.fields(cls)})


def save_entry(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write `arrays` and `meta` to `path` as an uncompressed .npz, atomically (a temporary
    file in the same directory, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, __meta__=np.array(json.dumps(meta)), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_entry(path: Path, key: str, names: list[str]) -> dict[str, np.ndarray] | None:
    """The arrays of the cache file at `path` if it holds `key` and every one of `names`,
    read in full (the zip's CRC checks every byte); None if it is missing; a corrupt or
    partial file (or one of another key) is reported in a warning and None returned, so the
    caller rebuilds it."""
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            if meta.get("key") != key:
                raise ValueError(f"it holds key {meta.get('key')!r}, not {key!r}")
            missing = sorted(set(names) - set(z.files))
            if missing:
                raise ValueError(f"it lacks {missing[:3]}")
            arrays = {name: z[name] for name in names} | {"__meta__": meta}
        _touch(path)
        return arrays
    except (
        OSError,
        ValueError,
        KeyError,
        EOFError,
        zipfile.BadZipFile,
        io.UnsupportedOperation,
    ) as e:
        warnings.warn(f"river bank cache {path} is unusable ({e}); rebuilding it", stacklevel=3)
        return None


# ---------------------------------------------------------------------------------------------
# Building


def _progress(total: int, desc: str, show: bool | None):
    show = total >= 32 if show is None else show
    return tqdm(total=total, desc=desc, unit="river", disable=not show, file=sys.stderr)


def _river_of(seed: int, config: GeneratorConfig):
    river = generate.generate_river(seed, config)
    _check_cover_size(river)
    return river


def _rules_of(seed: int, config: GeneratorConfig):
    """One river of a bank and its tables (a worker's task)."""
    river = _river_of(seed, config)
    return river, river_tables(river)


def _world_of(river, world_res: float, world_seed: int) -> WorldRasters:
    """One river's world rasters (a worker's task)."""
    check_world_size(river, world_res)
    return world_rasters_of(build_world(river, res=world_res, seed=world_seed))


def build_rules(
    seeds: range, config: GeneratorConfig, progress: bool | None = None, first: tuple = ()
) -> tuple[RiverTables, list[str], list]:
    """The stacked `RiverTables` of the rivers of `seeds`, their names and `River`s (`first`:
    the first few rivers, already generated)."""
    rivers, tables = list(first), [river_tables(r) for r in first]
    with _progress(len(seeds), "river bank: rivers", progress) as bar:
        bar.update(len(first))
        for seed in seeds[len(first) :]:
            river, table = _rules_of(seed, config)
            rivers.append(river)
            tables.append(table)
            bar.update()
    return stack_rules(tables), [r.name for r in rivers], rivers


def build_worlds(
    rivers: list,
    world_res: float,
    world_seed: int,
    progress: bool | None = None,
) -> tuple[WorldFrame, dict[str, np.ndarray]]:
    """The stacked camera frames and the flat rasters (end to end) of the rivers' worlds,
    written into arrays allocated once at their final size."""
    shapes = [world_shape(r, world_res) for r in rivers]
    cells = [raster_cells(nz, nx) for nz, nx in shapes]
    total = int(sum(cells))
    flat = {
        "height": np.empty(total, np.float32),
        "height_pairs": np.empty(total, np.uint32),
        "colour": np.empty(total, np.uint32),
    }
    frames, at = [], 0
    with _progress(len(rivers), "river bank: worlds", progress) as bar:
        for river, size in zip(rivers, cells, strict=True):
            r = _world_of(river, world_res, world_seed)
            for name, arr in flat.items():
                arr[at : at + size] = getattr(r, name)
            frames.append(r.frame)
            at += size
            bar.update()
    return stack_frames(frames, cells), flat


def load_or_build_bank(
    n_rivers: int,
    river_seed: int,
    config: GeneratorConfig,
    rasters: bool,
    world_res: float = 0.5,
    world_seed: int = 0,
    cache_dir: str | Path | None | bool = None,
    progress: bool | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The bank's arrays (NumPy, by their cache names) and its meta (names, seeds, sizes),
    loaded from the cache or built (and cached) after the memory check. One process builds
    it: two spawned workers were no faster on the shared 2 cores (docs/benchmarks.md)."""
    seeds = range(river_seed, river_seed + n_rivers)
    gen = dataclasses.asdict(config)
    rules_key = cache_key("rules", seeds=[seeds.start, seeds.stop], generator=gen)
    worlds_key = cache_key(
        "worlds", rules=rules_key, world_res=float(world_res), world_seed=int(world_seed)
    )
    root = None if cache_dir is False else Path(cache_dir) if cache_dir else cache_root()
    limit = cache_limit_bytes() if root is not None else None  # a bad bound fails first
    rules_names = [f"rules/{f.name}" for f in dataclasses.fields(RiverTables)]
    world_names = [f"frame/{f.name}" for f in dataclasses.fields(WorldFrame)]
    world_names += ["height", "height_pairs", "colour"]
    rules_path = None if root is None else root / f"{rules_key}.rules.npz"
    worlds_path = None if root is None else root / f"{worlds_key}.worlds.npz"
    arrays = load_entry(rules_path, rules_key, rules_names) if root else None
    worlds = None
    if rasters and root is not None:
        worlds = load_entry(worlds_path, worlds_key, world_names)
    if arrays is not None and (worlds is not None or not rasters):
        meta = arrays.pop("__meta__")
        if worlds is not None:
            meta = {**meta, **worlds.pop("__meta__")}
            arrays.update(worlds)
        prune_cache(root, (rules_path, worlds_path), limit)
        return arrays, meta
    # Sizes first: a bank too large for this machine is refused before it is built.
    sample = [_river_of(s, config) for s in seeds[:SIZE_SAMPLE]]
    sample_cells = [raster_cells(nz, nx) for nz, nx in (world_shape(r, world_res) for r in sample)]
    sample_rules = [_rules_bytes(river_tables(r)) for r in sample]
    check_bank_memory(n_rivers, sample_cells, sample_rules, rasters, estimated=True)
    rules, names, rivers = build_rules(seeds, config, progress, tuple(sample))
    meta = {"names": names, "seeds": [seeds.start, seeds.stop], "key": rules_key}
    arrays = _flatten("rules", rules)
    if rules_path is not None:
        save_entry(rules_path, arrays, meta)
    if rasters:
        cells = [raster_cells(nz, nx) for nz, nx in (world_shape(r, world_res) for r in rivers)]
        rule_bytes = [sum(a.nbytes for a in arrays.values()) // n_rivers]
        check_bank_memory(n_rivers, cells, rule_bytes, rasters, estimated=False)
        frame, flat = build_worlds(rivers, world_res, world_seed, progress)
        world_arrays = {**_flatten("frame", frame), **flat}
        world_meta = {"cells": int(sum(cells)), "key": worlds_key}
        if worlds_path is not None:
            save_entry(worlds_path, world_arrays, world_meta)
        arrays.update(world_arrays)
        meta = {**meta, "cells": int(sum(cells))}
    if root is not None:
        prune_cache(root, (rules_path, worlds_path), limit)
    return arrays, meta


def _to_device(arrays: dict[str, np.ndarray]) -> dict[str, jax.Array]:
    """Every array on the device, one at a time, each host copy dropped once it is there (so
    the peak is the bank plus its largest array)."""
    out = {}
    for name in sorted(arrays, key=lambda n: arrays[n].nbytes):
        out[name] = jax.device_put(arrays.pop(name))
        out[name].block_until_ready()
    return out


def bank_range(n_rivers: Any, river_seed: Any, split: Any) -> tuple[int, int]:
    """`(first seed, count)` of the bank these `make_river_bank` options give (`n_rivers` None:
    `DEFAULT_RIVERS` training rivers, or the `N_TEST_RIVERS` test rivers)."""
    if n_rivers is None:
        n_rivers = N_TEST_RIVERS if split == "test" else DEFAULT_RIVERS
    return bank_seeds(n_rivers, river_seed, split)


def generator_config(generator: GeneratorConfig | dict | None) -> GeneratorConfig:
    """The `GeneratorConfig` a bank option gives (a dict of its fields; None: the default); a
    ValueError naming anything else."""
    if isinstance(generator, dict):
        try:
            generator = GeneratorConfig(**generator)
        except TypeError as e:
            raise ValueError(f"generator = {generator!r}: {e}") from None
    config = GeneratorConfig() if generator is None else generator
    if not isinstance(config, GeneratorConfig):
        raise ValueError(f"generator = {generator!r}: expected a GeneratorConfig or a dict")
    return config


def make_river_bank(
    n_rivers: int | None = None,
    river_seed: int | None = None,
    split: str = "train",
    generator: GeneratorConfig | dict | None = None,
    world_res: float = 0.5,
    world_seed: int = 0,
    camera: str = "profiles",
    img_size: int | None = None,
    cache_dir: str | Path | None | bool = None,
    progress: bool | None = None,
    encoder_path: str | Path | None = None,
    **overrides: Any,
) -> tuple[RiverBankEnv, BankParams]:
    """Build (or load from the cache) a bank of generated rivers and its env (River-procgen-v0).

    Args:
        n_rivers: how many rivers: seeds `river_seed .. river_seed + n_rivers - 1` (default
            `DEFAULT_RIVERS` = 16 training rivers, or the 100 test rivers).
        river_seed: the first seed (default: the split's first, 0 or 1,000,000).
        split: "train" (seeds below 1,000,000) or "test" (the 100 seeds from 1,000,000).
        generator: a `GeneratorConfig` (or a dict of its fields); default the default one.
        world_res, world_seed, camera, img_size, and `EnvParams` fields: as River-v0's.
        cache_dir: where built banks are kept (default `cache_root()`); False: no cache.
        progress: show a progress bar while building (default: for 32 rivers or more).
    """
    params = river_params(img_size, world_res, encoder_path, options=BANK_OPTIONS, **overrides)
    if camera not in CAMERA_METHODS:
        raise ValueError(f"camera must be one of {CAMERA_METHODS}, got {camera!r}")
    config = generator_config(generator)
    seed0, n = bank_range(n_rivers, river_seed, split)
    rasters = params.obs_mode in ("rgb", "latent")
    arrays, meta = load_or_build_bank(
        n,
        seed0,
        config,
        rasters,
        world_res=float(world_res),
        world_seed=int(world_seed),
        cache_dir=cache_dir,
        progress=progress,
    )
    host_low = arrays["rules/state_low"].min(axis=0)
    host_high = arrays["rules/state_high"].max(axis=0)
    visited_len = int(arrays["rules/p_xz"].shape[1]) - 1
    groups = axis_groups(arrays["frame/boxes"], arrays["frame/box_valid"]) if rasters else None
    dev = _to_device(arrays)
    bank = RiverBank(
        rules=_unflatten(RiverTables, "rules", dev),
        frame=_unflatten(WorldFrame, "frame", dev) if rasters else None,
        height=dev.get("height"),
        height_pairs=dev.get("height_pairs"),
        colour=dev.get("colour"),
    )
    env = RiverBankEnv(
        names=tuple(meta["names"]),
        seeds=tuple(range(seed0, seed0 + n)),
        state_low=host_low,
        state_high=host_high,
        visited_len=visited_len,
        world_res=world_res,
        world_seed=world_seed,
        camera=camera,
        axis_groups=groups,
    )
    fields = {f.name: getattr(params, f.name) for f in dataclasses.fields(EnvParams)}
    return env, BankParams(**fields, bank=bank)
