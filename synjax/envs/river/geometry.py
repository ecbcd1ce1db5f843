"""River geometry: a closed Catmull-Rom spline sampled once (NumPy) into the segment table.

Conventions (Unity's, as in the reference build): x east, z north, y up; yaw 0 faces +z and grows
clockwise seen from above, so the forward vector is `(sin yaw, 0, cos yaw)` and the right vector
`(cos yaw, 0, -sin yaw)`.

A river is `N + 1` centreline points `p_0 .. p_N` (`p_N` equals `p_0`, closing the loop) with
unit tangents `t_i`, widths `w_i` and horizontal normals `n_i` (the right of the tangent, which is
the side of the Unity export's `pointsUp`). Segment `k` joins `p_k` and `p_{k+1}`. Banks are
`up_i = p_i + (w_i / 2) n_i` and `down_i = p_i - (w_i / 2) n_i`; the river polygon is
`up_0 .. up_N` followed by `down_N .. down_0` (tested with the even-odd rule); `y_water` is the
highest `y` over all bank points.

Rivers are data: either our JSON (`rivers/*.json`, control points `(x, y, z, width)`, optional
tributaries and bridges) or the Unity export format (`points`, `pointsUp`, `pointsDown`,
`tangents`, `widths`, `spline_origin_world`), whose points are used as they are.
"""

from __future__ import annotations

import dataclasses
import json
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

# The reference training river's bridge: at centreline point 47 (its mesh is unknown; ours).
REFERENCE_N = 152
REFERENCE_BRIDGE_INDEX = 47
REFERENCE_BRIDGE_XZ = (17.22, 68.20)


@dataclasses.dataclass(frozen=True)
class Bridge:
    """A bridge across the river at centreline point `index` (design, not a reference fact).

    The deck is a box across the river (long axis along the normal `n_i`), `deck_width` m along
    the river, spanning the river's width plus `overhang` m beyond each bank, between
    `deck_bottom` and `deck_top` m above `y_water`. With `piers`, a `PIER_SIZE` m square pier
    stands beyond each bank (never inside the valid polygon), from below the water up to the deck.
    """

    index: int
    deck_bottom: float = DECK_BOTTOM
    deck_top: float = DECK_TOP
    deck_width: float = DECK_WIDTH
    overhang: float = DECK_OVERHANG
    piers: bool = True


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
        control_points: (M, 4) the spline's control points (None for a Unity export).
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
) -> River:
    """Sample the closed spline through `(x, y, z, width)` control points at nearly equal arc length.

    The loop (3D arc length L, measured on a dense sampling) is cut into
    `N = max(8, round(L / segment_length))` segments; point k sits at arc length `k L / N`
    (found on the dense sampling, then evaluated exactly on the spline). `p_N = p_0` exactly.
    """
    ctrl = np.asarray(control_points, dtype=np.float64)
    if ctrl.ndim != 2 or ctrl.shape[1] != 4 or len(ctrl) < 4:
        raise ValueError(f"control points must be (M >= 4, 4) [x, y, z, width], got {ctrl.shape}")
    if (ctrl[:, 3] <= 0).any():
        raise ValueError("river widths must be positive")
    if segment_length <= 0:
        raise ValueError(f"segment_length must be positive, got {segment_length}")
    m = len(ctrl)
    u_dense = np.linspace(0.0, m, m * dense_per_span + 1)
    v_dense, _ = catmull_rom_closed(ctrl, u_dense)
    s_dense = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(v_dense[:, :3], axis=0), axis=1))]
    )
    total = s_dense[-1]
    n = max(8, int(round(total / segment_length)))
    u = np.interp(np.arange(n + 1) * total / n, s_dense, u_dense)
    u[-1] = 0.0  # close the loop exactly
    value, deriv = catmull_rom_closed(ctrl, u)
    points = value[:, :3]
    widths = np.maximum(value[:, 3], 0.5)
    tangents = deriv[:, :3] / np.linalg.norm(deriv[:, :3], axis=1, keepdims=True)
    normals = horizontal_normals(tangents)
    half = (widths / 2)[:, None]
    return _table(
        name,
        points,
        tangents,
        widths,
        normals,
        points + half * normals,
        points - half * normals,
        bridges=tuple(bridges),
        tributaries=tuple(tributaries),
        control_points=ctrl,
    )


def river_from_polyline(
    points_xz: Sequence[Sequence[float]], widths: Sequence[float] | float, name: str = "polyline",
    y: float = 0.0, bridges: Sequence[Bridge] = (),
) -> River:
    """A river whose centreline points are given as they are (a closed polyline, no spline).

    `points_xz` (N, 2) lists p_0 .. p_{N-1}; p_N = p_0 is appended. Tangents are the normalised
    central differences. For hand-made test rivers.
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
# Loading


def is_unity_export(data: dict[str, Any]) -> bool:
    return all(k in data for k in ("points", "pointsUp", "pointsDown", "tangents", "widths"))


def river_from_unity_export(
    data: dict[str, Any], name: str = "unity", bridges: Sequence[Bridge] | None = None
) -> River:
    """The Unity export's own points as they are (world = local + `spline_origin_world`).

    Bridges: the export has no bridge information; by default, when the file is the reference
    training river (N = 152 with point 47 within 2 m of the documented bridge position), the
    reference bridge is placed at point 47 with our default heights; otherwise there is none.
    """
    origin = np.asarray(data.get("spline_origin_world", [0.0, 0.0, 0.0]), dtype=np.float64)
    points = np.asarray(data["points"], dtype=np.float64) + origin
    up = np.asarray(data["pointsUp"], dtype=np.float64) + origin
    down = np.asarray(data["pointsDown"], dtype=np.float64) + origin
    tangents = np.asarray(data["tangents"], dtype=np.float64)
    widths = np.asarray(data["widths"], dtype=np.float64)
    n1 = len(points)
    if not (up.shape == down.shape == tangents.shape == (n1, 3) and widths.shape == (n1,)):
        raise ValueError("Unity export: points, pointsUp, pointsDown, tangents, widths disagree")
    normals = up - down
    normals[:, 1] = 0.0
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    if bridges is None:
        bridges = ()
        if n1 - 1 == REFERENCE_N:
            p = points[REFERENCE_BRIDGE_INDEX, [0, 2]]
            if np.hypot(*(p - np.asarray(REFERENCE_BRIDGE_XZ))) < 2.0:
                bridges = (Bridge(index=REFERENCE_BRIDGE_INDEX),)
    ctrl = data.get("controlPoints_xyzw")
    ctrl = None if ctrl is None else np.asarray(ctrl, dtype=np.float64)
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
    )


def unity_like_export(
    river: River, spacing_m: float = 8.0, seam_spacings: Sequence[float] = (1.2, 2.5, 5.0),
    per_span: int = 4, gap: Sequence[float] = (0.03, 0.0, 0.02),
) -> dict[str, Any]:
    """A river in the Unity export format, sampled the way the Unity exporter samples a spline.

    Control points are taken along `river`'s centreline (a `River`), `spacing_m` apart
    but closer together next to the seam (`seam_spacings`, growing away from it), and the last
    one lies `gap` off the first, as in the reference exports (so `p_N` misses `p_0` by a few
    cm). Each span of the closed Catmull-Rom spline through them is sampled at `per_span`
    uniform parameter steps, from the first control point to the last, so the segments next to
    the seam are short (short spans there, and the spline slows down near the nearly doubled
    point).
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
        "spline_origin_world": [0.0, 0.0, 0.0],
        "points": pts.tolist(),
        "pointsUp": (pts + half * normals).tolist(),
        "pointsDown": (pts - half * normals).tolist(),
        "tangents": tangents.tolist(),
        "widths": value[:, 3].tolist(),
        "controlPoints_xyzw": ctrl.tolist(),
    }


def _parse_bridges(items, points: np.ndarray) -> tuple[Bridge, ...]:
    out = []
    n = len(points) - 1
    for b in items:
        b = dict(b)
        if "index" in b:
            index = int(b.pop("index"))
        elif "at" in b:
            x, z = b.pop("at")
            d = np.hypot(points[:n, 0] - x, points[:n, 2] - z)
            index = int(np.argmin(d))
        else:
            raise ValueError(f"a bridge needs 'index' or 'at': {b}")
        if not 0 <= index < n:
            raise ValueError(f"bridge index {index} out of range 0..{n - 1}")
        bridge = Bridge(index=index, **b)
        if not 1.0 < bridge.deck_bottom < bridge.deck_top:
            raise ValueError(f"bridge heights must satisfy 1 < deck_bottom < deck_top: {bridge}")
        out.append(bridge)
    return tuple(out)


def river_from_dict(
    data: dict[str, Any],
    name: str | None = None,
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
) -> River:
    """A river from our JSON format or the Unity export format (detected by its keys)."""
    name = name or data.get("name", "river")
    if is_unity_export(data):
        if bridges is not None:
            bridges = _parse_bridges(
                [dataclasses.asdict(b) if isinstance(b, Bridge) else b for b in bridges],
                np.asarray(data["points"]) + np.asarray(data.get("spline_origin_world", [0, 0, 0])),
            )
        return river_from_unity_export(data, name=name, bridges=bridges)
    if "control_points" not in data:
        raise ValueError("river data needs 'control_points' (ours) or the Unity export keys")
    seg = float(segment_length or data.get("segment_length", 2.0))
    ctrl = np.asarray(data["control_points"], dtype=np.float64)
    tribs = []
    y0 = float(ctrl[:, 1].max())
    for trib in data.get("tributaries", []):
        c = np.asarray(trib["control_points"], dtype=np.float64)  # (M, 3): x, z, width
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError("tributary control points must be [x, z, width]")
        c4 = np.stack([c[:, 0], np.full(len(c), y0), c[:, 1], c[:, 2]], axis=1)
        tribs.append(catmull_rom_open(c4))
    river = river_from_control_points(ctrl, seg, name=name, tributaries=tribs)
    items = data.get("bridges", []) if bridges is None else bridges
    items = [dataclasses.asdict(b) if isinstance(b, Bridge) else b for b in items]
    return dataclasses.replace(river, bridges=_parse_bridges(items, river.points))


def load_river(
    river: str | Path = "default",
    segment_length: float | None = None,
    bridges: Sequence[Bridge] | Sequence[dict] | None = None,
) -> River:
    """Load a shipped river by name (`"default"`, `"heldout"`) or a JSON file (either format)."""
    if isinstance(river, str) and river in BUILTIN_RIVERS:
        path = RIVERS_DIR / BUILTIN_RIVERS[river]
        name = river
    else:
        path = Path(river)
        if not path.is_file():
            raise FileNotFoundError(
                f"river {river!r} is neither a shipped river ({sorted(BUILTIN_RIVERS)}) nor a file"
            )
        name = path.stem
    with open(path) as f:
        data = json.load(f)
    return river_from_dict(data, name=name, segment_length=segment_length, bridges=bridges)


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
    xz: np.ndarray, a: np.ndarray, b: np.ndarray, oa: np.ndarray, ob: np.ndarray,
    cutoff: float, tile: float = 16.0,
) -> np.ndarray:
    """For each point of `xz` (P, 2): the least over segments `a[k]-b[k]` (S, 2) of the
    distance to the segment minus an offset interpolated along it (`oa[k]` at `a`, `ob[k]` at
    `b`, both >= 0), exact where it is below `cutoff`, `inf` (or a value >= cutoff) elsewhere.

    The points are bucketed into square tiles of `tile` m, and each segment into the tiles its
    bounding box, grown by `cutoff` and its larger offset, covers; a tile then looks only at its
    segments, so the cost grows with the points plus the segments, not with their product.
    """
    xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(xz), np.inf)
    if len(xz) == 0 or len(a) == 0:
        return out
    ab = b - a
    ll = np.maximum((ab**2).sum(1), 1e-12)
    reach = np.maximum(oa, ob) + cutoff + 1e-6
    mn = xz.min(axis=0)
    cell = np.floor((xz - mn) / tile).astype(np.int64)
    top = cell.max(axis=0)
    key = cell[:, 0] * (top[1] + 1) + cell[:, 1]
    order = np.argsort(key, kind="stable")
    sk = key[order]
    starts = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    ends = np.concatenate([starts[1:], [len(sk)]])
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
    pair_key = ((np.repeat(lo[:, 0], count) + local // rows) * (top[1] + 1)
                + np.repeat(lo[:, 1], count) + local % rows)
    pos = np.minimum(np.searchsorted(tile_keys, pair_key), len(tile_keys) - 1)
    hit = tile_keys[pos] == pair_key
    seg, pos = seg[hit], pos[hit]
    by_tile = np.argsort(pos, kind="stable")
    seg, pos = seg[by_tile], pos[by_tile]
    firsts = np.flatnonzero(np.concatenate([[True], pos[1:] != pos[:-1]])) if len(pos) else []
    lasts = np.concatenate([firsts[1:], [len(pos)]]) if len(pos) else []
    for f, e in zip(firsts, lasts, strict=True):
        g = pos[f]
        s = seg[f:e]
        idx = order[starts[g] : ends[g]]
        p = xz[idx, None, :]
        sa, sab, sll = a[s], ab[s], ll[s]
        tt = np.clip(((p - sa) * sab).sum(-1) / sll, 0.0, 1.0)
        dd = np.linalg.norm(p - (sa + tt[..., None] * sab), axis=-1)
        out[idx] = (dd - (oa[s] + tt * (ob[s] - oa[s]))).min(axis=1)
    return out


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
            off = w / 2 + 0.3 + PIER_SIZE / 2
            bottom, top = yw - 1.0, yw + br.deck_bottom
            for sgn in (1.0, -1.0):
                c = p[[0, 2]] + sgn * off * a
                rows.append(
                    [c[0], (bottom + top) / 2, c[1], PIER_SIZE / 2, (top - bottom) / 2,
                     PIER_SIZE / 2, a[0], a[1], k, 1]
                )
    return np.asarray(rows, dtype=np.float64).reshape(-1, 10)
