"""River geometry: a closed Catmull-Rom spline sampled once (NumPy) into the segment table.

Loads our JSON format and the Unity export (`load_river`, `river_from_dict`), validating the
whole file first: every problem is a `RiverFileError` naming the file, the field and the value.
Conventions, the polygon and the coordinates: docs/environments.md, "Geometry and the world";
each bad input and its error: the table in its "River-v0".
"""

from __future__ import annotations

import dataclasses
import difflib
import errno
import functools
import hashlib
import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

RIVERS_DIR = Path(__file__).resolve().parent / "rivers"
BUILTIN_RIVERS = {"default": "default.json", "heldout": "heldout.json"}

# Bridge defaults (heights above y_water, metres). See `Bridge`.
DECK_BOTTOM = 6.5
DECK_TOP = 8.0
DECK_WIDTH = 3.0
DECK_OVERHANG = 4.0
PIER_SIZE = 1.0

# Validation limits (see `load_river`).
MIN_CONTROL_POINTS = 4  # a closed uniform Catmull-Rom span needs 4 control points
MIN_SEGMENTS = 8  # also the floor of our sampler's N
MAX_SEGMENTS = 50_000  # centreline samples: every step scans all N + 1 points, N flags per state
MAX_CONTROL_POINTS = 10_000  # the arc length is measured on 256 dense samples per span
MIN_TRIBUTARY_POINTS = 2
# The narrowest river (m): the drone's own collision box (2 x env.AGENT_HALF). Narrower widths,
# in a file or where the spline through the widths dips between control points, are refused.
MIN_WIDTH = 0.5
# The most a river (its points and tributaries, with their half widths) may span along x or z
# (m): 2**23 = world.MAX_WORLD_CELLS, the longest side any raster of at most that many cells
# has at 1 m a cell (the env's reset cover) or finer, so nothing sized by the extent is built
# before the rasters' own cell checks run.
MAX_EXTENT_M = float(2**23)
# The highest |y| (m) of any point: the world's heights and the camera are float32 in world y,
# which keep 1 mm steps up to 16 km (and 65 km steps at 1e12).
MAX_HEIGHT_M = 10_000.0

# The keys of a river file. Ours: `name` and `description` are free text.
OUR_KEYS = ("name", "description", "segment_length", "control_points", "tributaries", "bridges")
TRIBUTARY_KEYS = ("control_points",)

# The reference training river's bridge: at centreline point 47 (its mesh is unknown; ours).
REFERENCE_N = 152
REFERENCE_BRIDGE_INDEX = 47
REFERENCE_BRIDGE_XZ = (17.22, 68.20)


@dataclasses.dataclass(frozen=True)
class Bridge:
    """A bridge across the river at centreline point `index` (design, not a reference fact).

    The deck is a box across the river (long axis along the normal `n_i`), `deck_width` m along
    the river, spanning the river's width plus `overhang` m beyond each bank, between
    `deck_bottom` and `deck_top` m above `y_water`. With `piers`, a `pier_size` m square pier
    (`PIER_SIZE` by default) stands beyond each bank (never inside the valid polygon), from below
    the water up to the deck. In a river file a bridge is a dict of these fields, with `at`:
    [x, z] (the nearest centreline point, in the file's coordinates) instead of `index` if wanted.
    """

    index: int
    deck_bottom: float = DECK_BOTTOM
    deck_top: float = DECK_TOP
    deck_width: float = DECK_WIDTH
    overhang: float = DECK_OVERHANG
    piers: bool = True
    pier_size: float = PIER_SIZE


BRIDGE_FIELDS = tuple(f.name for f in dataclasses.fields(Bridge))


class RiverFileError(ValueError):
    """A problem in a river file (or river data): the message names the source, field and value.

    Attributes: `source` (e.g. "river file '/path/r.json'"), `field` (e.g. "bridges[0].index"),
    `value` (the offending value), `problem` (what is wrong). The message reads
    `source: field = value: problem`, or `source: field: problem` when the problem itself says
    the value (`show_value=False`, e.g. where a centreline crosses itself).
    """

    def __init__(self, source: str, field: str, value: Any, problem: str, show_value=True):
        self.source, self.field, self.value, self.problem = source, field, value, problem
        self.show_value = show_value
        shown = f" = {_brief(value)}" if show_value else ""
        super().__init__(f"{source}: {field}{shown}: {problem}")

    def __reduce__(self):  # picklable (e.g. across processes) despite the extra arguments
        args = (self.source, self.field, self.value, self.problem, self.show_value)
        return self.__class__, args


class RiverFileNotFoundError(RiverFileError, FileNotFoundError):
    """A river file that does not exist (both a `ValueError` and a `FileNotFoundError`)."""


def _brief(value: Any, limit: int = 120) -> str:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, float | np.floating):
        return repr(float(value))
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 4] + " ..."


@dataclasses.dataclass(frozen=True, eq=False)
class River:
    """The segment table of one river (NumPy, float64; the env casts what it needs).

    Attributes:
        name: a label.
        points: (N + 1, 3) centreline points; `points[N]` closes the loop onto `points[0]`.
        tangents: (N + 1, 3) unit tangents.
        widths: (N + 1,) widths (m).
        normals: (N + 1, 3) unit horizontal normals (right of the tangent, y = 0).
        up, down: (N + 1, 3) bank points `p +- (w / 2) n`.
        polygon: (2N + 2, 2) the river polygon in (x, z): `up_0 .. up_N, down_N .. down_0`.
        arclength: (N + 1,) cumulative arc length along the centreline (arclength[0] = 0).
        y_water: the highest bank-point `y`.
        bridges: the bridges.
        tributaries: list of (M, 4) sampled open polylines `(x, y, z, width)` drawn as water,
            outside the valid polygon.
        control_points: (M, 4) the spline's control points (for a Unity export, its
            `controlPoints_xyzw` or None).
        origin: (3,) `(x, 0, z)` subtracted from the file's coordinates when loading
            (file = local + origin; zeros for rivers made from arrays).
        source: where the river came from (names it in error messages).
    """

    name: str
    points: np.ndarray
    tangents: np.ndarray
    widths: np.ndarray
    normals: np.ndarray
    up: np.ndarray
    down: np.ndarray
    polygon: np.ndarray
    arclength: np.ndarray
    y_water: float
    bridges: tuple[Bridge, ...] = ()
    tributaries: tuple[np.ndarray, ...] = ()
    control_points: np.ndarray | None = None
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    source: str = ""

    @property
    def n_segments(self) -> int:
        return len(self.points) - 1

    @property
    def length(self) -> float:
        return float(self.arclength[-1])

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """(x_min, x_max, z_min, z_max) of the polygon and tributaries, plus a margin."""
        pts = [self.polygon]
        for trib in self.tributaries:
            r = trib[:, 3:4] / 2
            pts.append(np.concatenate([trib[:, [0, 2]] - r, trib[:, [0, 2]] + r]))
        allp = np.concatenate(pts)
        lo, hi = allp.min(0) - margin, allp.max(0) + margin
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


# ---------------------------------------------------------------------------------------------
# Catmull-Rom splines


def _catmull_rom(p0, p1, p2, p3, t):
    """Uniform Catmull-Rom between p1 and p2 at t in [0, 1] (broadcasts); value and derivative."""
    t = t[..., None]
    t2, t3 = t * t, t * t * t
    a = 2 * p1
    b = p2 - p0
    c = 2 * p0 - 5 * p1 + 4 * p2 - p3
    d = -p0 + 3 * p1 - 3 * p2 + p3
    value = 0.5 * (a + b * t + c * t2 + d * t3)
    deriv = 0.5 * (b + 2 * c * t + 3 * d * t2)
    return value, deriv


def catmull_rom_closed(ctrl: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed uniform Catmull-Rom spline through `ctrl` (M, D) at parameters u in [0, M).

    Span `i` (u in [i, i + 1)) runs from ctrl[i] to ctrl[i + 1]. Returns values and du-derivatives.
    """
    ctrl = np.asarray(ctrl, dtype=np.float64)
    m = len(ctrl)
    u = np.mod(np.asarray(u, dtype=np.float64), m)
    i = np.minimum(np.floor(u).astype(int), m - 1)
    t = u - i
    return _catmull_rom(ctrl[(i - 1) % m], ctrl[i], ctrl[(i + 1) % m], ctrl[(i + 2) % m], t)


def catmull_rom_open(ctrl: np.ndarray, n_per_span: int = 8) -> np.ndarray:
    """An open Catmull-Rom polyline through `ctrl` (M, D), end points repeated as phantoms."""
    ctrl = np.asarray(ctrl, dtype=np.float64)
    ext = np.concatenate([ctrl[:1], ctrl, ctrl[-1:]])
    out = []
    t = np.arange(n_per_span) / n_per_span
    for i in range(len(ctrl) - 1):
        v, _ = _catmull_rom(ext[i], ext[i + 1], ext[i + 2], ext[i + 3], t)
        out.append(v)
    out.append(ctrl[-1:])
    return np.concatenate(out)


def horizontal_normals(tangents: np.ndarray) -> np.ndarray:
    """Unit horizontal normals to the right of the tangents: `(t_z, 0, -t_x)` normalised."""
    n = np.stack([tangents[:, 2], np.zeros(len(tangents)), -tangents[:, 0]], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _table(name, points, tangents, widths, normals, up, down, **extra) -> River:
    polygon = np.concatenate([up[:, [0, 2]], down[::-1][:, [0, 2]]])
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arclength = np.concatenate([[0.0], np.cumsum(seg)])
    y_water = float(max(up[:, 1].max(), down[:, 1].max()))
    return River(
        name=name,
        points=points,
        tangents=tangents,
        widths=widths,
        normals=normals,
        up=up,
        down=down,
        polygon=polygon,
        arclength=arclength,
        y_water=y_water,
        **extra,
    )


def river_from_control_points(
    control_points: Sequence[Sequence[float]],
    segment_length: float = 2.0,
    name: str = "river",
    bridges: Sequence[Bridge] = (),
    tributaries: Sequence[np.ndarray] = (),
    dense_per_span: int = 256,
    origin: Sequence[float] | None = None,
    source: str | None = None,
) -> River:
    """Sample the closed spline through `(x, y, z, width)` control points at nearly equal arc length.

    The loop (horizontal arc length L, in (x, z), measured on a dense sampling: the rules are
    horizontal, and heights only set `y_water`) is cut into `N = max(8, round(L / segment_length))`
    segments; point k sits at horizontal arc length `k L / N` (found on the dense sampling, then
    evaluated exactly on the spline). `p_N = p_0` exactly. The points are used in the frame they
    are given in (`origin` is only recorded). Raises a `RiverFileError` (naming `source`) for
    malformed, non-finite or non-positive input, a width below `MIN_WIDTH` (at a control point
    or where the spline through the widths dips between two), a height beyond `MAX_HEIGHT_M`, a
    sampling of more than `MAX_SEGMENTS` segments, a centreline or bank that crosses itself, a
    bank turned inside out (`bank_folds`: half the width beyond the bend's radius) and banks
    that meet.
    """
    source = source or f"river {name!r}"
    ctrl = _rows(
        source,
        "control_points",
        control_points,
        4,
        "[x, y, z, width]",
        MIN_CONTROL_POINTS,
        MAX_CONTROL_POINTS,
    )
    _positive(source, "control_points", ctrl[:, 3], "the width (4th column)", column=3)
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    file_ctrl = ctrl + np.concatenate([origin, [0.0]])  # as the file has them, for messages
    _at_least_min_width(source, "control_points", ctrl[:, 3], "the width (4th column)", column=3)
    _within_height(source, "control_points", file_ctrl[:, 1], column=1)
    seg_len = _number(source, "segment_length", segment_length, positive=True)
    m = len(ctrl)
    u_dense = np.linspace(0.0, m, m * dense_per_span + 1)
    v_dense, _ = catmull_rom_closed(ctrl, u_dense)
    s_dense = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(v_dense[:, [0, 2]], axis=0), axis=1))]
    )
    total = s_dense[-1]
    if not total > 0:
        raise RiverFileError(
            source, "control_points", file_ctrl, "the loop through them has no length"
        )
    n_float = total / seg_len
    if not n_float < MAX_SEGMENTS + 0.5:
        raise RiverFileError(
            source,
            "segment_length",
            segment_length,
            f"the loop, {total:.1f} m long horizontally, would be sampled into {n_float:.4g} "
            f"segments, over the limit of MAX_SEGMENTS = {MAX_SEGMENTS} (every step scans all "
            "N + 1 centreline points and each state carries N visited flags); use a longer "
            "segment_length",
        )
    n = max(MIN_SEGMENTS, int(round(n_float)))
    u = np.interp(np.arange(n + 1) * total / n, s_dense, u_dense)
    u[-1] = 0.0  # close the loop exactly
    value, deriv = catmull_rom_closed(ctrl, u)
    points = value[:, :3]
    widths = value[:, 3]
    span = np.floor(u).astype(int) % m  # the control point each sampled point's span starts at
    thin = np.flatnonzero(~(widths >= MIN_WIDTH))
    if len(thin):
        k = int(thin[np.argmin(widths[thin])])
        j = int(span[k])
        raise RiverFileError(
            source,
            f"control_points[{j}]",
            file_ctrl[j],
            f"the spline through the widths dips to {widths[k]:.3g} m at sampled point {k}, "
            f"between this control point and control point {(j + 1) % m} (a Catmull-Rom "
            f"overshoot next to a sharp change of width), below MIN_WIDTH = {MIN_WIDTH} m (the "
            "drone's own box): make the change of width more gradual",
        )
    speed_xz = np.hypot(deriv[:, 0], deriv[:, 2])
    if not (speed_xz > 1e-9 * max(1.0, total)).all():
        k = int(np.argmin(speed_xz))
        raise RiverFileError(
            source,
            "control_points",
            file_ctrl[span[k]],
            f"the spline has no horizontal direction at its sampled point {k} (in the span from "
            f"this control point, index {span[k]}): repeated or vertical points?",
        )
    tangents = deriv[:, :3] / np.linalg.norm(deriv[:, :3], axis=1, keepdims=True)
    normals = horizontal_normals(tangents)
    half = (widths / 2)[:, None]
    up, down = points + half * normals, points - half * normals
    lines = {
        "the centreline sampled from them": points,
        "its right bank (p + w/2 n)": up,
        "its left bank (p - w/2 n)": down,
    }
    for what, line in lines.items():
        _check_simple(source, "control_points", what, line, origin)
    for what, bank in list(lines.items())[1:]:
        folds = bank_folds(points, bank)
        if len(folds):
            i, problem = _fold_problem(what, int(folds[0]), points, widths, origin)
            raise RiverFileError(
                source,
                f"control_points[{span[i]}]",
                file_ctrl[span[i]],
                f"{problem} (in the span from this control point)",
            )
    _check_banks_apart(source, "control_points", up, down, origin)
    return _table(
        name,
        points,
        tangents,
        widths,
        normals,
        up,
        down,
        bridges=tuple(bridges),
        tributaries=tuple(tributaries),
        control_points=ctrl,
        origin=origin,
        source=source,
    )


def river_from_polyline(
    points_xz: Sequence[Sequence[float]],
    widths: Sequence[float] | float,
    name: str = "polyline",
    y: float = 0.0,
    bridges: Sequence[Bridge] = (),
) -> River:
    """A river whose centreline points are given as they are (a closed polyline, no spline).

    `points_xz` (N, 2) lists p_0 .. p_{N-1}; p_N = p_0 is appended. Tangents are the normalised
    central differences. For hand-made test rivers (not validated, not re-centred).
    """
    p = np.asarray(points_xz, dtype=np.float64)
    w = np.broadcast_to(np.asarray(widths, dtype=np.float64), (len(p),))
    t2 = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
    t = np.stack([t2[:, 0], np.zeros(len(p)), t2[:, 1]], axis=1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    pts = np.stack([p[:, 0], np.full(len(p), y), p[:, 1]], axis=1)
    pts, t, w = (np.concatenate([a, a[:1]]) for a in (pts, t, w))
    n = horizontal_normals(t)
    half = (w / 2)[:, None]
    return _table(name, pts, t, w, n, pts + half * n, pts - half * n, bridges=tuple(bridges))


# ---------------------------------------------------------------------------------------------
# Validation helpers (each problem a RiverFileError naming the source, the field and the value)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _number(source: str, field: str, value: Any, positive: bool = False) -> float:
    """A finite (and, if asked, positive) JSON number."""
    if not _is_number(value):
        raise RiverFileError(source, field, value, "must be a number")
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise RiverFileError(source, field, value, "must be finite (no NaN or infinity)")
    if positive and not v > 0:
        raise RiverFileError(source, field, value, "must be positive")
    return v


def _rows(
    source: str,
    field: str,
    value: Any,
    cols: int | None,
    what: str,
    min_rows: int,
    max_rows: int | None = None,
) -> np.ndarray:
    """A JSON list of `cols`-number rows (or of numbers, `cols=None`) as a finite float64 array.

    The first malformed or non-finite element is named in the error; so is a row count below
    `min_rows` or above `max_rows`.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise RiverFileError(source, field, value, f"must be a list of {what}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        arr = None
    want = 1 if cols is None else 2
    if arr is None or arr.ndim != want or (cols is not None and arr.shape[1] != cols):
        if len(value) == 0:
            arr = np.zeros((0,) if cols is None else (0, cols))
        else:
            for i, row in enumerate(value):
                if cols is None:
                    _number(source, f"{field}[{i}]", row)
                    continue
                if not isinstance(row, list | tuple) or len(row) != cols:
                    raise RiverFileError(source, f"{field}[{i}]", row, f"must be {what}")
                for j, v in enumerate(row):
                    _number(source, f"{field}[{i}][{j}]", v)
            raise RiverFileError(source, field, value, f"must be a list of {what}")
    bad = np.argwhere(~np.isfinite(arr))
    if len(bad):
        idx = tuple(int(k) for k in bad[0])
        raise RiverFileError(
            source,
            field + "".join(f"[{k}]" for k in idx),
            float(arr[idx]),
            "must be finite (no NaN or infinity)",
        )
    if min_rows == max_rows and len(arr) != min_rows:
        raise RiverFileError(source, f"len({field})", len(arr), f"needs exactly {min_rows} {what}")
    if len(arr) < min_rows:
        raise RiverFileError(source, f"len({field})", len(arr), f"needs at least {min_rows} {what}")
    if max_rows is not None and len(arr) > max_rows:
        raise RiverFileError(
            source, f"len({field})", len(arr), f"over the limit of {max_rows} {what}"
        )
    return arr


def _positive(source: str, field: str, values: np.ndarray, what: str, column: int | None = None):
    bad = np.flatnonzero(~(values > 0))
    if len(bad):
        i = int(bad[0])
        where = f"{field}[{i}]" + ("" if column is None else f"[{column}]")
        raise RiverFileError(source, where, float(values[i]), f"{what} must be positive")


def _at_least_min_width(
    source: str, field: str, values: np.ndarray, what: str, column: int | None = None
):
    bad = np.flatnonzero(~(values >= MIN_WIDTH))
    if len(bad):
        i = int(bad[0])
        where = f"{field}[{i}]" + ("" if column is None else f"[{column}]")
        raise RiverFileError(
            source,
            where,
            float(values[i]),
            f"{what} is below MIN_WIDTH = {MIN_WIDTH} m: a river narrower than "
            "the drone's own 0.5 m box cannot be flown along",
        )


def _within_height(
    source: str, field: str, ys: np.ndarray, column: int | None = None, note: str = ""
):
    bad = np.flatnonzero(~(np.abs(ys) <= MAX_HEIGHT_M))
    if len(bad):
        i = int(bad[np.argmax(np.abs(ys[bad]))])
        where = f"{field}[{i}]" + ("" if column is None else f"[{column}]")
        raise RiverFileError(
            source,
            where,
            float(ys[i]),
            f"the height y{note} is beyond +-MAX_HEIGHT_M = {MAX_HEIGHT_M:g} m "
            "(the world's heights and the camera are float32 in world y)",
        )


def _check_extent(source: str, rows: Sequence[tuple[str, np.ndarray, int, int, int | None]]):
    """A `RiverFileError` when the points of `rows` span more than `MAX_EXTENT_M` along x or z.

    Each of `rows` is (field, (K, C) rows as the file has them, the x column, the z column, the
    width column or None); the first are the main river's. The error names the row farthest
    from the main river's median point (its half width included).
    """
    parts = []
    for field, arr, cx, cz, cw in rows:
        half = np.zeros(len(arr)) if cw is None else arr[:, cw] / 2
        parts.append((field, arr, arr[:, [cx, cz]], half))
    lo = np.min([(xz - h[:, None]).min(axis=0) for *_, xz, h in parts], axis=0)
    hi = np.max([(xz + h[:, None]).max(axis=0) for *_, xz, h in parts], axis=0)
    if (hi - lo <= MAX_EXTENT_M).all():
        return
    centre = np.median(parts[0][2], axis=0)
    reach = [np.abs(xz - centre).max(axis=1) + h for *_, xz, h in parts]
    k = int(np.argmax([r.max() for r in reach]))
    i = int(np.argmax(reach[k]))
    span = hi - lo
    with_width = "" if rows[k][4] is None else " (with its half width)"
    raise RiverFileError(
        source,
        f"{parts[k][0]}[{i}]",
        parts[k][1][i].tolist(),
        f"this point{with_width} makes the river span {span[0]:.4g} x {span[1]:.4g} m (x by "
        f"z), over the limit of MAX_EXTENT_M = {MAX_EXTENT_M:.0f} m along either axis",
    )


def bend_radii(points: np.ndarray) -> np.ndarray:
    """(N + 1,) the radius (m) of the circle through each centreline point and its two
    neighbours in (x, z) (inf where they are collinear), around the closed loop: point N, which
    closes it, counts as point 0 (a Unity export's p_N misses p_0 by a few cm)."""
    q = np.asarray(points, dtype=np.float64)[:-1][:, [0, 2]]
    a, c = np.roll(q, 1, axis=0), np.roll(q, -1, axis=0)
    ab, bc, ca = (np.linalg.norm(v, axis=1) for v in (q - a, c - q, a - c))
    cross = np.abs((q - a)[:, 0] * (c - q)[:, 1] - (q - a)[:, 1] * (c - q)[:, 0])
    radii = np.full(len(q), np.inf)
    bent = cross > 0
    radii[bent] = ab[bent] * bc[bent] * ca[bent] / (2 * cross[bent])
    return np.append(radii, radii[0])


def bank_folds(points: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """Indices k of the segments along which `bank` runs backwards: where, in (x, z),
    `bank[k + 1] - bank[k]` points against `points[k + 1] - points[k]` (the bank is turned inside
    out there, whether or not it also crosses itself)."""
    dp = np.diff(points[:, [0, 2]], axis=0)
    db = np.diff(bank[:, [0, 2]], axis=0)
    return np.flatnonzero((dp * db).sum(axis=1) < 0)


def _fold_problem(
    what: str, k: int, points: np.ndarray, widths: np.ndarray, origin: np.ndarray
) -> tuple[int, str]:
    """(i, problem): of the ends of folded segment `k`, the centreline point `i` whose half
    width comes nearest to (or beyond) its bend radius, and the words of the problem."""
    radii = bend_radii(points)
    i = min((k, k + 1), key=lambda j: radii[j] - widths[j] / 2)
    x, z = (round(float(v), 3) + 0.0 for v in points[i, [0, 2]] + origin[[0, 2]])
    return i, (
        f"{what} turns back on itself (inside out) at centreline point {i}, (x, z) = "
        f"({x:.3f}, {z:.3f}) (file coordinates): the river is {widths[i]:.3g} m wide there and "
        f"bends with a radius of {radii[i]:.3g} m, and an inner bank turns inside out where the "
        "half width exceeds the bend's radius: make the river narrower there or the bend gentler"
    )


def _check_banks_apart(
    source: str,
    field: str,
    up: np.ndarray,
    down: np.ndarray,
    origin: np.ndarray,
    names: tuple[str, str] = ("right bank", "left bank"),
):
    """A `RiverFileError` if the banks `up` and `down` (N + 1, 3) cross or touch each other in
    (x, z) (each bank's own crossings are `_check_simple`'s). The river polygon's two edges
    across the river at the seam are left out: they touch both banks by construction."""
    n = len(up) - 1
    poly = np.concatenate([up[:, [0, 2]], down[::-1][:, [0, 2]], up[:1, [0, 2]]])
    pairs = polyline_crossings(poly, closed=True)
    pairs = pairs[(pairs[:, 0] < n) & (pairs[:, 1] > n) & (pairs[:, 1] < 2 * n + 1)]
    if len(pairs) == 0:
        return
    i, j = (int(v) for v in pairs[0])
    x, z = _meeting_point(poly, i, j, origin)
    raise RiverFileError(
        source,
        field,
        (x, z),
        f"the {names[0]} (segment {i}) and the {names[1]} (segment {2 * n - j}) meet at "
        f"(x, z) = ({x:.3f}, {z:.3f}) (file coordinates): the banks must keep the river between "
        "them",
        show_value=False,
    )


def _meeting_point(xz: np.ndarray, i: int, j: int, origin: np.ndarray) -> tuple[float, float]:
    """Where segments `i` and `j` of the polyline `xz` meet, in file coordinates (rounded)."""
    a1, a2 = xz[i], xz[j]
    d1 = xz[min(i + 1, len(xz) - 1)] - a1
    d2 = xz[min(j + 1, len(xz) - 1)] - a2
    den = d1[0] * d2[1] - d1[1] * d2[0]
    t = ((a2 - a1)[0] * d2[1] - (a2 - a1)[1] * d2[0]) / den if den != 0 else 0.0
    at = a1 + np.clip(t, 0.0, 1.0) * d1 + origin[[0, 2]]
    x, z = (round(float(v), 3) + 0.0 for v in at)
    return x, z


def polyline_crossings(xz: np.ndarray, closed: bool = True, first_only: bool = False) -> np.ndarray:
    """(K, 2) index pairs `i < j` of non-adjacent segments of a polyline that cross or touch.

    Segment k joins `xz[k]` and `xz[k + 1]` (`xz` (P, 2)); consecutive repeated points are
    dropped first (indices are those of the segments' first points in `xz`). Adjacent segments
    (sharing a point, and the first and last ones when `closed`) are excluded. Candidate pairs
    come from a uniform grid of the segments' midpoints with cells as large as the longest
    segment (two segments that meet have midpoints in the same or neighbouring cells); each is
    tested with orientation signs (vectorised NumPy; collinear overlaps count).
    """
    xz = np.asarray(xz, dtype=np.float64)
    keep = np.concatenate([[True], (np.diff(xz, axis=0) != 0).any(axis=1)])
    idx = np.flatnonzero(keep)
    p = xz[idx]
    a, b = p[:-1], p[1:]
    n_seg = len(a)
    if n_seg < 3:
        return np.zeros((0, 2), np.int64)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    cell = float(np.max(hi - lo))
    mid = (a + b) / 2
    g = np.floor((mid - mid.min(axis=0)) / cell).astype(np.int64) + 1
    width = int(g[:, 1].max()) + 2
    key = g[:, 0] * width + g[:, 1]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    found = []
    for chunk in range(0, n_seg, 4096):
        seg = np.arange(chunk, min(chunk + 4096, n_seg))
        for dx in (-1, 0, 1):
            for dz in (-1, 0, 1):
                target = key[seg] + dx * width + dz
                first = np.searchsorted(sorted_key, target, "left")
                count = np.searchsorted(sorted_key, target, "right") - first
                i = np.repeat(seg, count)
                offs = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
                j = order[np.repeat(first, count) + offs]
                ok = (j > i + 1) & ~(closed & (i == 0) & (j == n_seg - 1))
                i, j = i[ok], j[ok]
                ok = (lo[i] <= hi[j]).all(axis=1) & (lo[j] <= hi[i]).all(axis=1)
                i, j = i[ok], j[ok]
                hit = _segments_meet(a[i], b[i], a[j], b[j])
                if hit.any():
                    found.append(np.stack([idx[i[hit]], idx[j[hit]]], axis=1))
                    if first_only:
                        return found[0][:1]
    if not found:
        return np.zeros((0, 2), np.int64)
    return np.unique(np.concatenate(found), axis=0)


def _segments_meet(a1, b1, a2, b2) -> np.ndarray:
    """Whether segments a1-b1 and a2-b2 (rows) cross or touch (orientation signs + boxes)."""

    def orient(p, q, r):
        return np.sign(
            (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])
        )

    o1, o2 = orient(a1, b1, a2), orient(a1, b1, b2)
    o3, o4 = orient(a2, b2, a1), orient(a2, b2, b1)
    box = (np.minimum(a1, b1) <= np.maximum(a2, b2)).all(axis=1) & (
        np.minimum(a2, b2) <= np.maximum(a1, b1)
    ).all(axis=1)
    return (o1 * o2 <= 0) & (o3 * o4 <= 0) & box


def _check_simple(source: str, field: str, what: str, line: np.ndarray, origin: np.ndarray):
    """A `RiverFileError` if the closed polyline `line` (K, 3) crosses itself in (x, z)."""
    xz = line[:, [0, 2]]
    pairs = polyline_crossings(xz, closed=True, first_only=True)
    if len(pairs) == 0:
        return
    i, j = (int(v) for v in pairs[0])
    x, z = _meeting_point(xz, i, j, origin)
    hint = (
        "a river must be a simple closed loop"
        if "centreline" in what
        else "the bank folds over where a bend is tighter than half the river's width: make the "
        "river narrower there or the bend gentler"
    )
    raise RiverFileError(
        source,
        field,
        (x, z),
        f"{what} crosses itself: segments {i} and {j} meet at (x, z) = ({x:.3f}, {z:.3f}) "
        f"(file coordinates); {hint}",
        show_value=False,
    )


def _recentre_offset(xz: np.ndarray) -> np.ndarray:
    """(x, 0, z): the centre of the bounding box of `xz` (K, 2), rounded to whole metres."""
    c = np.round((xz.min(axis=0) + xz.max(axis=0)) / 2)
    return np.array([c[0], 0.0, c[1]])


# ---------------------------------------------------------------------------------------------
# Loading


UNITY_KEYS = ("points", "pointsUp", "pointsDown", "tangents", "widths")
# All the keys of a Unity export (those of shared/data/river_spline_train.json, whose
# `traingleDensity`, `width`, `vertsInShape` and `note` describe its mesh and are not used), and
# our free-text `name` and `description`.
UNITY_FILE_KEYS = (
    *UNITY_KEYS,
    "spline_origin_world",
    "controlPoints_xyzw",
    "note",
    "traingleDensity",
    "width",
    "vertsInShape",
    "name",
    "description",
)


def is_unity_export(data: dict[str, Any]) -> bool:
    return isinstance(data, dict) and all(k in data for k in UNITY_KEYS)


def river_from_unity_export(
    data: dict[str, Any],
    name: str = "unity",
    bridges: Sequence[Bridge] | None = None,
    source: str | None = None,
) -> River:
    """The Unity export's own points as they are (world = local + `spline_origin_world`), then
    re-centred (docs/environments.md, "Geometry and the world"; `River.origin` is what was
    subtracted from the world coordinates).

    Validated first: `points`, `pointsUp`, `pointsDown`, `tangents` (n1, 3) and `widths` (n1,)
    finite, at least `MIN_SEGMENTS + 1` points (the floor of our own sampler: a coarser loop turns
    45 degrees or more per point on average, so its banks fold over unless the river is many
    widths across) and at most `MAX_SEGMENTS + 1`, `widths` and the horizontal distance from
    `pointsUp` to `pointsDown` at least `MIN_WIDTH`, heights within `MAX_HEIGHT_M`, an extent
    within `MAX_EXTENT_M`, horizontal tangents at every point, no crossing of the centreline or
    a bank, no bank turned inside out and no bank meeting the other.

    Bridges: the export has no bridge information; by default, when the file is the reference
    training river (N = 152 with point 47 within 2 m of the documented bridge position), the
    reference bridge is placed at point 47 with our default heights; otherwise there is none.
    """
    source = source or f"river {name!r}"
    n_max = MAX_SEGMENTS + 1
    n_min = MIN_SEGMENTS + 1
    origin_world = np.zeros(3)
    if data.get("spline_origin_world") is not None:
        origin_world = _rows(
            source,
            "spline_origin_world",
            data["spline_origin_world"],
            None,
            "numbers [x, y, z]",
            3,
            3,
        )
    points = _rows(source, "points", data["points"], 3, "[x, y, z] points", n_min, n_max)
    n1 = len(points)
    arrays = {"points": points}
    for key in ("pointsUp", "pointsDown", "tangents"):
        arrays[key] = _rows(source, key, data[key], 3, "[x, y, z] rows (one per point)", n1, n1)
    widths = _rows(source, "widths", data["widths"], None, "numbers (one per point)", n1, n1)
    _positive(source, "widths", widths, "a width")
    _at_least_min_width(source, "widths", widths, "the width")
    points, up, down = (arrays[k] + origin_world for k in ("points", "pointsUp", "pointsDown"))
    note = " (world: with spline_origin_world)" if origin_world[1] else ""
    for key, line in (("points", points), ("pointsUp", up), ("pointsDown", down)):
        _within_height(source, key, line[:, 1], column=1, note=note)
    _check_extent(
        source,
        [
            (k, v, 0, 2, None)
            for k, v in (("points", points), ("pointsUp", up), ("pointsDown", down))
        ],
    )
    tangents = arrays["tangents"]
    normals = up - down
    normals[:, 1] = 0.0
    gap = np.linalg.norm(normals, axis=1)
    if not (gap >= MIN_WIDTH).all():
        i = int(np.flatnonzero(~(gap >= MIN_WIDTH))[0])
        problem = (
            f"equals pointsDown[{i}] horizontally: a zero-width river there (no bank normal)"
            if not gap[i] > 0
            else f"is {gap[i]:.3g} m from pointsDown[{i}] horizontally, below MIN_WIDTH = "
            f"{MIN_WIDTH} m: a river narrower than the drone's own 0.5 m box cannot be "
            "flown along"
        )
        raise RiverFileError(source, f"pointsUp[{i}]", arrays["pointsUp"][i], problem)
    normals /= gap[:, None]
    t_xz = np.hypot(tangents[:, 0], tangents[:, 2])
    if not (t_xz > 0).all():
        i = int(np.flatnonzero(~(t_xz > 0))[0])
        raise RiverFileError(source, f"tangents[{i}]", tangents[i], "has no horizontal direction")
    if bridges is None:
        bridges = ()
        if n1 - 1 == REFERENCE_N:
            p = points[REFERENCE_BRIDGE_INDEX, [0, 2]]
            if np.hypot(*(p - np.asarray(REFERENCE_BRIDGE_XZ))) < 2.0:
                bridges = (Bridge(index=REFERENCE_BRIDGE_INDEX),)
    ctrl = data.get("controlPoints_xyzw")
    offset = _recentre_offset(points[:, [0, 2]])
    if ctrl is not None:
        ctrl = _rows(source, "controlPoints_xyzw", ctrl, 4, "[x, y, z, width]", 0)
        ctrl = ctrl + np.concatenate([origin_world - offset, [0.0]])
    points, up, down = points - offset, up - offset, down - offset
    for field, what, line in (
        ("points", "the centreline", points),
        ("pointsUp", "the bank", up),
        ("pointsDown", "the bank", down),
    ):
        _check_simple(source, field, what, line, offset)
    for field, line in (("pointsUp", up), ("pointsDown", down)):
        folds = bank_folds(points, line)
        if len(folds):
            i, problem = _fold_problem(f"the bank {field}", int(folds[0]), points, widths, offset)
            raise RiverFileError(
                source,
                f"{field}[{int(folds[0])}]",
                (line[int(folds[0])] + offset).tolist(),
                problem,
            )
    _check_banks_apart(
        source, "pointsUp, pointsDown", up, down, offset, ("bank pointsUp", "bank pointsDown")
    )
    return _table(
        name,
        points,
        tangents,
        widths,
        normals,
        up,
        down,
        bridges=tuple(bridges),
        control_points=ctrl,
        origin=offset,
        source=source,
    )


def unity_like_export(
    river: River,
    spacing_m: float = 8.0,
    seam_spacings: Sequence[float] = (1.2, 2.5, 5.0),
    per_span: int = 4,
    gap: Sequence[float] = (0.03, 0.0, 0.02),
) -> dict[str, Any]:
    """A river in the Unity export format, sampled the way the Unity exporter samples a spline.

    Control points are taken along `river`'s centreline (a `River`), `spacing_m` apart
    but closer together next to the seam (`seam_spacings`, growing away from it), and the last
    one lies `gap` off the first, as in the reference exports (so `p_N` misses `p_0` by a few
    cm). Each span of the closed Catmull-Rom spline through them is sampled at `per_span`
    uniform parameter steps, from the first control point to the last, so the segments next to
    the seam are short (short spans there, and the spline slows down near the nearly doubled
    point). Its `spline_origin_world` is `river.origin`, so its world coordinates are those of
    the river's own file.
    """
    length = river.length
    near = np.cumsum(seam_spacings)
    inner = np.arange(near[-1] + spacing_m, length - near[-1] - spacing_m / 2, spacing_m)
    s = np.concatenate([[0.0], near, inner, length - near[::-1]])
    xyzw = np.concatenate([river.points, river.widths[:, None]], axis=1)
    ctrl = np.stack([np.interp(s, river.arclength, xyzw[:, j]) for j in range(4)], axis=1)
    ctrl = np.concatenate([ctrl, (ctrl[0] + np.array([*gap, 0.0]))[None]])
    u = np.arange(per_span * (len(ctrl) - 1) + 1) / per_span
    value, deriv = catmull_rom_closed(ctrl, u)
    value[-1] = ctrl[-1]
    tangents = deriv[:, :3] / np.linalg.norm(deriv[:, :3], axis=1, keepdims=True)
    normals = horizontal_normals(tangents)
    pts, half = value[:, :3], value[:, 3:4] / 2
    return {
        "spline_origin_world": [float(v) for v in river.origin],
        "points": pts.tolist(),
        "pointsUp": (pts + half * normals).tolist(),
        "pointsDown": (pts - half * normals).tolist(),
        "tangents": tangents.tolist(),
        "widths": value[:, 3].tolist(),
        "controlPoints_xyzw": ctrl.tolist(),
    }


def _unknown_keys(
    source: str,
    where: str,
    mapping: dict,
    known: Sequence[str],
    what: str,
    known_label: str = "known",
    also: Sequence[str] = (),
    also_what: str = "",
):
    """A `RiverFileError` naming the first key of `mapping` not in `known`, with the nearest
    known key (or one of `also`, the keys of `also_what`, the other format) when one is close:
    "did you mean ...?"."""
    for key in mapping:
        if key in known:
            continue
        if key in also:
            hint = f": it is a key of {also_what}, and a file holds one format"
        else:
            close = difflib.get_close_matches(str(key), [*known, *also], n=1)
            hint = f": did you mean {close[0]!r}?" if close else ""
        raise RiverFileError(
            source,
            f"{where}{key}",
            mapping[key],
            f"unknown {what} {key!r}{hint} ({known_label}: {', '.join(known)})",
        )


def _parse_bridges(
    items, river: River, source: str = "river", field: str = "bridges"
) -> tuple[Bridge, ...]:
    """Bridges from dicts (or `Bridge`s), validated: known fields only, exactly one of `index`
    (an int in 0..N-1) or `at` ([x, z] in the file's coordinates: `river.origin` is subtracted),
    finite numbers, positive `deck_width`, `overhang` and `pier_size`, `piers` a bool, and
    `1 < deck_bottom < deck_top` (metres above `y_water`). An `at` must be on the main river:
    not in a tributary's water outside the river polygon, and within the deck's reach of the
    nearest centreline point i (half the width there, plus the overhang, plus half the longer
    segment next to i)."""
    if not isinstance(items, list | tuple):
        raise RiverFileError(source, field, items, "must be a list of bridges (dicts)")
    points, origin = river.points, river.origin
    n = len(points) - 1
    known = ("at", *BRIDGE_FIELDS)
    out = []
    for k, item in enumerate(items):
        where = f"{field}[{k}]"
        if isinstance(item, Bridge):
            item = dataclasses.asdict(item)
        if not isinstance(item, dict):
            raise RiverFileError(source, where, item, "a bridge must be a dict of bridge fields")
        _unknown_keys(source, f"{where}.", item, known, "bridge field")
        b = dict(item)
        if ("index" in b) == ("at" in b):
            raise RiverFileError(
                source,
                where,
                item,
                "a bridge needs exactly one of 'index' (a centreline point) or 'at' ([x, z])",
            )
        at = None
        if "index" in b:
            index = b.pop("index")
            if (
                not isinstance(index, int | np.integer)
                or isinstance(index, bool)
                or not 0 <= index < n
            ):
                raise RiverFileError(
                    source,
                    f"{where}.index",
                    index,
                    f"must be an integer centreline point index in 0..{n - 1}",
                )
            index = int(index)
        else:
            at = _rows(source, f"{where}.at", b.pop("at"), None, "numbers [x, z]", 2, 2)
            index = int(np.argmin(np.hypot(*(points[:n, [0, 2]] - (at - origin[[0, 2]])).T)))
        for key in ("deck_bottom", "deck_top", "deck_width", "overhang", "pier_size"):
            if key in b:
                size = key not in ("deck_bottom", "deck_top")
                b[key] = _number(source, f"{where}.{key}", b[key], positive=size)
        if "piers" in b and not isinstance(b["piers"], bool | np.bool_):
            raise RiverFileError(source, f"{where}.piers", b["piers"], "must be true or false")
        bridge = Bridge(index=index, **b)
        if not bridge.deck_bottom > 1.0:
            raise RiverFileError(
                source,
                f"{where}.deck_bottom",
                bridge.deck_bottom,
                "must be above 1 m (heights are metres above y_water; the "
                "volume's floor is at 1 m)",
            )
        if not bridge.deck_top > bridge.deck_bottom:
            raise RiverFileError(
                source,
                f"{where}.deck_top",
                bridge.deck_top,
                f"must be above deck_bottom = {bridge.deck_bottom}",
            )
        if at is not None:
            _check_bridge_on_river(source, f"{where}.at", at, bridge, river)
        out.append(bridge)
    return tuple(out)


def _check_bridge_on_river(source: str, field: str, at: np.ndarray, bridge: Bridge, river: River):
    """A `RiverFileError` when a bridge's `at` (file coordinates) is not on the main river."""
    i = bridge.index
    xz = at - river.origin[[0, 2]]
    p = river.points[:, [0, 2]]
    dist = float(np.hypot(*(p[i] - xz)))
    x, z = (round(float(v), 3) + 0.0 for v in p[i] + river.origin[[0, 2]])
    nearest = f"the main river's nearest centreline point {i}, (x, z) = ({x:.3f}, {z:.3f})"
    in_main = bool(points_in_polygon(xz[None], river.polygon)[0])
    for t, trib in enumerate(river.tributaries):
        a, w = trib[:, [0, 2]], trib[:, 3]
        inside = segment_clearance(xz[None], a[:-1], a[1:], w[:-1] / 2, w[1:] / 2, 0.0)[0]
        if not in_main and inside < 0:
            raise RiverFileError(
                source,
                field,
                at.tolist(),
                f"is on tributaries[{t}] ({-inside:.2f} m inside its water), not on the main "
                f"river: {nearest}, is {dist:.1f} m away; bridges cross the main river",
            )
    seg = np.diff(river.arclength)
    reach = river.widths[i] / 2 + bridge.overhang + max(seg[i - 1], seg[i]) / 2
    if not dist <= reach:
        raise RiverFileError(
            source,
            field,
            at.tolist(),
            f"is {dist:.1f} m from {nearest}, beyond the bridge's reach of {reach:.2f} m (half "
            f"the width there {river.widths[i] / 2:.2f} + overhang {bridge.overhang:g} + half "
            "the longer adjacent segment): a bridge crosses the main river, so put `at` on it",
        )


def river_from_dict(
    data: dict[str, Any],
    name: str | None = None,
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
    source: str | None = None,
) -> River:
    """A river from our JSON format or the Unity export format (detected by its keys).

    Everything is validated before the river is sampled or built (see `load_river`), and the
    coordinates are re-centred (docs/environments.md, "Geometry and the world"). Our format:
    `control_points` (at least `MIN_CONTROL_POINTS` = 4 rows [x, y, z, width], the fewest a
    closed uniform Catmull-Rom spline is made of, at most `MAX_CONTROL_POINTS`), optional
    `segment_length` (m, default 2), `tributaries` (each with `control_points`: at least 2 rows
    [x, z, width]) and `bridges` (`Bridge` fields; `at` in the file's coordinates), and
    free-text `name` and `description`. `bridges` given here replace the file's. A key of
    neither format is an error.
    """
    label = name or (data.get("name") if isinstance(data, dict) else None) or "river"
    source = source or f"river data {str(label)!r}"
    if not isinstance(data, dict):
        raise RiverFileError(
            source, "(top level)", type(data).__name__, "a river file must hold a JSON object"
        )
    unity = "control_points" not in data and any(k in data for k in UNITY_KEYS)
    formats = {True: (UNITY_FILE_KEYS, "a Unity export"), False: (OUR_KEYS, "our format")}
    (known, this), (other, that) = formats[unity], formats[not unity]
    _unknown_keys(source, "", data, known, "key", f"{this}'s keys", also=other, also_what=that)
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise RiverFileError(source, key, data[key], "must be a string (free text)")
    name = str(label)
    if unity:
        missing = [k for k in UNITY_KEYS if k not in data]
        if missing:
            raise RiverFileError(
                source,
                "control_points",
                None,
                "missing: a river needs 'control_points' (our format) or all of the Unity "
                f"export keys {', '.join(UNITY_KEYS)} (this one lacks {', '.join(missing)})",
                show_value=False,
            )
        river = river_from_unity_export(
            data, name=name, source=source, bridges=None if bridges is None else ()
        )
        if bridges is not None:
            river = dataclasses.replace(
                river, bridges=_parse_bridges(list(bridges), river, source, "bridges (argument)")
            )
        return river
    if "control_points" not in data:
        raise RiverFileError(
            source,
            "control_points",
            None,
            "missing: a river needs 'control_points' (our format) or all of the Unity export "
            f"keys {', '.join(UNITY_KEYS)}",
            show_value=False,
        )
    if segment_length is None:
        seg = _number(source, "segment_length", data.get("segment_length", 2.0), positive=True)
    else:
        seg = _number(source, "segment_length (argument)", segment_length, positive=True)
    ctrl = _rows(
        source,
        "control_points",
        data["control_points"],
        4,
        "[x, y, z, width] control points",
        MIN_CONTROL_POINTS,
        MAX_CONTROL_POINTS,
    )
    _positive(source, "control_points", ctrl[:, 3], "the width (4th column)", column=3)
    trib_items = data.get("tributaries", [])
    if not isinstance(trib_items, list):
        raise RiverFileError(source, "tributaries", trib_items, "must be a list of tributaries")
    trib_rows = []
    for k, trib in enumerate(trib_items):
        if not isinstance(trib, dict) or "control_points" not in trib:
            raise RiverFileError(
                source,
                f"tributaries[{k}]",
                trib,
                "a tributary needs 'control_points': [[x, z, width], ...]",
            )
        _unknown_keys(source, f"tributaries[{k}].", trib, TRIBUTARY_KEYS, "tributary key")
        c = _rows(
            source,
            f"tributaries[{k}].control_points",
            trib["control_points"],
            3,
            "[x, z, width] points",
            MIN_TRIBUTARY_POINTS,
            MAX_CONTROL_POINTS,
        )
        _positive(
            source, f"tributaries[{k}].control_points", c[:, 2], "the width (3rd column)", column=2
        )
        trib_rows.append(c)
    _check_extent(
        source,
        [("control_points", ctrl, 0, 2, 3)]
        + [(f"tributaries[{k}].control_points", c, 0, 1, 2) for k, c in enumerate(trib_rows)],
    )
    offset = _recentre_offset(ctrl[:, [0, 2]])
    ctrl = ctrl - np.concatenate([offset, [0.0]])
    y0 = float(ctrl[:, 1].max())
    tribs = [
        catmull_rom_open(
            np.stack(
                [c[:, 0] - offset[0], np.full(len(c), y0), c[:, 1] - offset[2], c[:, 2]], axis=1
            )
        )
        for c in trib_rows
    ]
    river = river_from_control_points(
        ctrl, seg, name=name, tributaries=tribs, origin=offset, source=source
    )
    items = data.get("bridges", []) if bridges is None else bridges
    field = "bridges" if bridges is None else "bridges (argument)"
    if isinstance(items, tuple):
        items = list(items)
    return dataclasses.replace(river, bridges=_parse_bridges(items, river, source, field))


def load_river(
    river: str | Path = "default",
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
) -> River:
    """Load a shipped river by name (`"default"`, `"heldout"`) or a JSON file (either format).

    The file is validated before anything is built; every problem raises a `RiverFileError`
    (a `ValueError`; a missing file a `RiverFileNotFoundError`, also a `FileNotFoundError`)
    naming the file, the field and the value: a missing, unreadable or symlink-loop file,
    invalid JSON, unknown keys (at the top, in a tributary or a bridge; "did you mean ...?"
    when one is close), malformed or non-finite numbers, non-positive sizes or
    `segment_length`, widths below `MIN_WIDTH`, heights beyond `MAX_HEIGHT_M`, an extent beyond
    `MAX_EXTENT_M`, deck heights not `1 < deck_bottom < deck_top`, too few points (4 control
    points, 9 points of a Unity export), more than `MAX_CONTROL_POINTS` control points or
    `MAX_SEGMENTS` centreline segments, a bridge `index` that is not an int in 0..N-1 or an
    `at` off the main river (on a tributary, or beyond the deck's reach), a tributary without
    `control_points`, and a centreline or bank that crosses itself, a bank turned inside out or
    banks that meet. The world raster's size is checked where the world resolution is known
    (`synjax.envs.river.world.check_world_size`).

    The river's `name` is `content_name(...)`: the shipped river's name for the shipped
    content, else the file's `name` key (or "river" / "unity") and a digest of the content,
    never the file's name (so a file named `default.json` is not taken for the shipped river).
    """
    if isinstance(river, str) and river in BUILTIN_RIVERS:
        path = RIVERS_DIR / BUILTIN_RIVERS[river]
        source = f"shipped river {river!r} ({path})"
    else:
        path = Path(river)
        source = f"river file '{path}'"
        if _symlink_loop(path):
            raise RiverFileError(source, "river_path", str(river), SYMLINK_LOOP)
        if not path.exists():
            raise RiverFileNotFoundError(
                source,
                "river_path",
                str(river),
                f"no such file (nor a shipped river: {', '.join(sorted(BUILTIN_RIVERS))})",
            )
        if not path.is_file():
            raise RiverFileError(source, "river_path", str(river), "is not a file")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise RiverFileError(
            source, "river_path", str(river), f"cannot be read: {e.strerror or e}"
        ) from None
    except UnicodeDecodeError as e:
        raise RiverFileError(
            source, "(contents)", f"byte {e.start}", "not UTF-8 text, so not JSON"
        ) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise RiverFileError(
            source,
            "(contents)",
            None,
            f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}",
            show_value=False,
        ) from None
    except RecursionError:
        raise RiverFileError(
            source, "(contents)", None, "invalid JSON: nested too deeply", show_value=False
        ) from None
    built = river_from_dict(data, segment_length=segment_length, bridges=bridges, source=source)
    return dataclasses.replace(built, name=content_name(data, segment_length, bridges))


SYMLINK_LOOP = "is a symlink loop (following its links leads back to it)"


def _symlink_loop(path: Path) -> bool:
    try:
        os.stat(path)
    except OSError as e:
        return e.errno == errno.ELOOP
    return False


def resolve_river_path(river_path: str | Path) -> Path:
    """The absolute path of a river file, symlinks resolved (a missing file's as it is: loading
    it says so). A `RiverFileError` naming the path for a symlink loop."""
    path = Path(river_path)
    source = f"river file '{path}'"
    if _symlink_loop(path):
        raise RiverFileError(source, "river_path", str(river_path), SYMLINK_LOOP)
    try:
        return path.resolve()
    except (OSError, RuntimeError) as e:  # RuntimeError: a loop met on the way (Python < 3.13)
        raise RiverFileError(
            source, "river_path", str(river_path), f"cannot be resolved: {e}"
        ) from None


# ---------------------------------------------------------------------------------------------
# Names from content (the env's name, which recordings are checked against)

OUR_CONTENT_KEYS = ("segment_length", "control_points", "tributaries", "bridges")
UNITY_CONTENT_KEYS = (*UNITY_KEYS, "spline_origin_world", "controlPoints_xyzw", "bridges")
NAME_DIGITS = 10  # hex digits of the content digest in a name


def _canonical(value: Any) -> Any:
    """`value` as plain JSON data, every number a float (2 and 2.0 alike)."""
    if isinstance(value, Bridge):
        value = dataclasses.asdict(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if _is_number(value):
        return float(value)
    if value is None or isinstance(value, bool | str):
        return value
    return repr(value)


def content_digest(
    data: dict[str, Any],
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
) -> str:
    """The sha256 (hex) of what defines the river `data` makes: for our format its
    `segment_length` (2 when absent), `control_points`, `tributaries` and `bridges`; for a
    Unity export its points, banks, tangents, widths, `spline_origin_world` and
    `controlPoints_xyzw`; with `load_river`'s `segment_length` (our format) and `bridges` in
    place of the file's. Free text (`name`, `description`, `note`) and the Unity mesh settings
    do not count."""
    if is_unity_export(data):
        content = {k: data.get(k) for k in UNITY_CONTENT_KEYS}
    else:
        content = {"segment_length": 2.0, "tributaries": [], "bridges": []}
        content |= {k: data[k] for k in OUR_CONTENT_KEYS if k in data}
        if segment_length is not None:
            content["segment_length"] = segment_length
    if bridges is not None:
        content["bridges"] = list(bridges)
    text = json.dumps(_canonical(content), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _shipped_digests() -> dict[str, str]:
    return {
        content_digest(json.loads((RIVERS_DIR / f).read_text())): name
        for name, f in BUILTIN_RIVERS.items()
    }


def content_name(
    data: dict[str, Any],
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
) -> str:
    """The name of the river `data` makes (`load_river` gives it; `RiverEnv.name` is
    `River[<name>]`, which recorded demonstrations are checked against): a shipped river's name
    ("default", "heldout") when its content (`content_digest`) is that river's, else
    `<label>-<the digest's first NAME_DIGITS hex digits>`, with label the file's `name` (letters,
    digits and `._-` kept, at most 40) or else "river" ("unity" for a Unity export). So the
    name follows the content, never the file's name."""
    digest = content_digest(data, segment_length, bridges)
    shipped = _shipped_digests().get(digest)
    if shipped is not None:
        return shipped
    label = data.get("name") if isinstance(data.get("name"), str) else ""
    label = re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_")[:40]
    label = label or ("unity" if is_unity_export(data) else "river")
    return f"{label}-{digest[:NAME_DIGITS]}"


# ---------------------------------------------------------------------------------------------
# Polygon test (NumPy; the env has its own jnp twin with the same arithmetic)


def points_in_polygon(xz: np.ndarray, polygon: np.ndarray, band: float = 2.0) -> np.ndarray:
    """Even-odd rule: for each (x, z) in `xz` (..., 2), whether it is inside `polygon` (V, 2).

    A horizontal ray toward +x counts the edges it crosses; an edge counts when its end points
    lie on either side of the point's z (one strictly above, the other at or below). The points
    are grouped by horizontal bands of `band` m and each group is tested against the edges whose
    z-range meets its band (the only ones that can straddle its points' z), so the cost grows
    with points times edges per band, not points times all edges; the answer is the same.
    """
    xz = np.asarray(xz, dtype=np.float64)
    shape = xz.shape[:-1]
    xz = xz.reshape(-1, 2)
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    dz = np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    zlo, zhi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    z0 = float(zlo.min())
    out = np.zeros(len(xz), dtype=bool)
    # Points below every edge or at / above every edge straddle none: outside.
    live = np.flatnonzero((xz[:, 1] >= z0) & (xz[:, 1] < zhi.max()))
    k = np.floor((xz[live, 1] - z0) / band).astype(np.int64)
    order = np.argsort(k, kind="stable")
    live, k = live[order], k[order]
    starts = np.flatnonzero(np.concatenate([[True], k[1:] != k[:-1]])) if len(k) else []
    for g, start in enumerate(starts):
        end = starts[g + 1] if g + 1 < len(starts) else len(k)
        lo = z0 + k[start] * band
        # A margin of a band each way covers any rounding of the band index.
        e = np.flatnonzero((zlo <= lo + 2 * band) & (zhi >= lo - band))
        ea, eb, edz = a[e], b[e], dz[e]
        for c0 in range(start, end, 4096):
            idx = live[c0 : min(c0 + 4096, end)]
            px, pz = xz[idx, 0:1], xz[idx, 1:2]
            straddle = (ea[:, 1] > pz) != (eb[:, 1] > pz)
            x_cross = ea[:, 0] + (pz - ea[:, 1]) * (eb[:, 0] - ea[:, 0]) / edz
            out[idx] = (straddle & (px < x_cross)).sum(-1) % 2 == 1
    return out.reshape(shape)


def segment_clearance(
    xz: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    oa: np.ndarray,
    ob: np.ndarray,
    cutoff: float,
    tile: float = 3.0,
) -> np.ndarray:
    """For each point of `xz` (P, 2): the least over segments `a[k]-b[k]` (S, 2) of the
    distance to the segment minus an offset interpolated along it (`oa[k]` at `a`, `ob[k]` at
    `b`, both >= 0), exact where it is below `cutoff`, `inf` (or a value >= cutoff) elsewhere.

    The points are bucketed into square tiles of `tile` m, and each segment into the tiles its
    bounding box, grown by `cutoff` and its larger offset, covers. Within a tile of half
    diagonal `r` a segment's value moves by at most `L r` from its value at the tile's centre
    (`L = 1 + |ob - oa| / length`, the value's Lipschitz bound), so a tile keeps only the
    segments whose value at its centre minus `L r` is at most the least centre value plus
    `L r` (and below `cutoff`): every point's least value comes from a kept segment, computed
    by the same arithmetic as over all segments, so the answer is the same, at a cost that
    grows with the points times the few segments near each, not with their product.
    """
    xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(xz), np.inf)
    if len(xz) == 0 or len(a) == 0:
        return out
    ab = b - a
    ll = np.maximum((ab**2).sum(1), 1e-12)
    lip = 1.0 + np.abs(ob - oa) / np.sqrt(ll)
    reach = np.maximum(oa, ob) + cutoff + 1e-6
    mn = xz.min(axis=0)
    cell = np.floor((xz - mn) / tile).astype(np.int64)
    top = cell.max(axis=0)
    key = cell[:, 0] * (top[1] + 1) + cell[:, 1]
    order = np.argsort(key, kind="stable")
    sk = key[order]
    starts = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    counts = np.diff(np.concatenate([starts, [len(sk)]]))
    tile_keys = sk[starts]
    # (segment, tile) pairs: the tiles each segment's grown box covers that hold points.
    lo = np.floor((np.minimum(a, b) - reach[:, None] - mn) / tile).astype(np.int64)
    hi = np.floor((np.maximum(a, b) + reach[:, None] - mn) / tile).astype(np.int64)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, top)
    span = np.maximum(hi - lo + 1, 0)
    count = span[:, 0] * span[:, 1]
    seg = np.repeat(np.arange(len(a)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    rows = np.repeat(span[:, 1], count)
    cx = np.repeat(lo[:, 0], count) + local // rows
    cz = np.repeat(lo[:, 1], count) + local % rows
    pair_key = cx * (top[1] + 1) + cz
    pos = np.minimum(np.searchsorted(tile_keys, pair_key), len(tile_keys) - 1)
    hit = tile_keys[pos] == pair_key
    seg, pos, cx, cz = seg[hit], pos[hit], cx[hit], cz[hit]
    if len(seg) == 0:
        return out
    by_tile = np.argsort(pos, kind="stable")
    seg, pos, cx, cz = seg[by_tile], pos[by_tile], cx[by_tile], cz[by_tile]
    # Each pair's value at its tile's centre, and the bounds it gives over the tile.
    g = _clearance_values(
        mn[0] + (cx + 0.5) * tile, mn[1] + (cz + 0.5) * tile, seg, a, ab, ll, oa, ob
    )
    slack = lip[seg] * (tile * np.sqrt(0.5)) + 1e-3
    firsts = np.flatnonzero(np.concatenate([[True], pos[1:] != pos[:-1]]))
    upper = np.full(len(tile_keys), np.inf)
    upper[pos[firsts]] = np.minimum.reduceat(g + slack, firsts)
    keep = (g - slack <= upper[pos]) & (g - slack < cutoff)
    seg, pos = seg[keep], pos[keep]
    k_tile = np.bincount(pos, minlength=len(tile_keys))  # kept segments per tile
    k_first = np.cumsum(k_tile) - k_tile
    # (point, kept segment) pairs, point-major: each point's values are contiguous.
    k_point = np.repeat(k_tile, counts)  # per point, in `order`
    has = k_point > 0
    pts = np.repeat(order, k_point)
    first = np.cumsum(k_point) - k_point
    j = np.arange(len(pts)) - np.repeat(first, k_point)
    s = seg[np.repeat(np.repeat(k_first, counts), k_point) + j]
    vals = _clearance_values(xz[pts, 0], xz[pts, 1], s, a, ab, ll, oa, ob)
    if has.any():
        out[order[has]] = np.minimum.reduceat(vals, first[has])
    return out


def _clearance_values(px, pz, s, a, ab, ll, oa, ob):
    """Distance from points (px, pz) to segments `s` minus the offset interpolated along them,
    one value per (point, segment) pair (the arithmetic of a sum over (x, z) and of the norm,
    written per component)."""
    ax, az, abx, abz = a[s, 0], a[s, 1], ab[s, 0], ab[s, 1]
    tt = np.clip(((px - ax) * abx + (pz - az) * abz) / ll[s], 0.0, 1.0)
    dx = px - (ax + tt * abx)
    dz = pz - (az + tt * abz)
    o0 = oa[s]
    return np.sqrt(dx * dx + dz * dz) - (o0 + tt * (ob[s] - o0))


# ---------------------------------------------------------------------------------------------
# Bridge boxes

BOX_DECK, BOX_PIER = 0, 1


def bridge_boxes(river: River) -> np.ndarray:
    """The bridges' boxes, (B, 10) float64 rows, in world coordinates:

    `cx, cy, cz, half_a, half_y, half_b, ux, uz, bridge, kind`: centre, half extents along the
    horizontal unit axis `a = (ux, uz)` (across the river), the vertical, and `b = (uz, -ux)`
    (along the river), the bridge's number, and `BOX_DECK` or `BOX_PIER`. An empty (0, 10) array
    when there are no bridges.
    """
    rows = []
    yw = river.y_water
    for k, br in enumerate(river.bridges):
        i = br.index
        p, n, w = river.points[i], river.normals[i], river.widths[i]
        a = np.array([n[0], n[2]]) / np.hypot(n[0], n[2])
        yc = yw + (br.deck_bottom + br.deck_top) / 2
        hy = (br.deck_top - br.deck_bottom) / 2
        rows.append([p[0], yc, p[2], w / 2 + br.overhang, hy, br.deck_width / 2, a[0], a[1], k, 0])
        if br.piers:
            off = w / 2 + 0.3 + br.pier_size / 2
            bottom, top = yw - 1.0, yw + br.deck_bottom
            for sgn in (1.0, -1.0):
                c = p[[0, 2]] + sgn * off * a
                rows.append(
                    [
                        c[0],
                        (bottom + top) / 2,
                        c[1],
                        br.pier_size / 2,
                        (top - bottom) / 2,
                        br.pier_size / 2,
                        a[0],
                        a[1],
                        k,
                        1,
                    ]
                )
    return np.asarray(rows, dtype=np.float64).reshape(-1, 10)
