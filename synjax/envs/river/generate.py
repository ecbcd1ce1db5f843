"""Generated rivers: a pure function of a seed and a `GeneratorConfig` gives a river file.

`generate_river_data(seed, config)` returns the file dict (our JSON format), `generate_river`
its `River` table (validated by `geometry.river_from_dict`); `python -m
synjax.envs.river.generate` writes files and pictures. The loop, the flyability bounds, the
tributaries and bridges, the bad inputs: docs/environments.md, "Generated rivers".
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from synjax.envs.river import geometry
from synjax.envs.river.env import FORWARD_STEP, YAW_STEP_DEG
from synjax.envs.river.geometry import River, RiverFileError
from synjax.envs.river.world import MAX_WORLD_CELLS, WORLD_MARGIN_M

# The circle the drone flies at 1 m a step and 10 degrees a step (its 1 m chords turn 10 deg).
TURN_RADIUS_M = FORWARD_STEP / (2 * math.sin(math.radians(YAW_STEP_DEG / 2)))
SPLINE_SAMPLES_PER_SPAN = 32  # curvature samples per span of the centreline spline
MAX_LOOP_SHAPE = 0.3  # deeper lobes pinch the loop toward its centre
MAX_ANGLE_JITTER = 0.4  # of the spacing: the control points keep their angular order
MIN_GENERATED_WIDTH = 1.0  # m: twice the drone's box (geometry.MIN_WIDTH)
SEGMENT_LENGTH_RANGE_M = (0.5, 4.0)  # the reference river's segments are 0.45 to 4.0 m
WIDTH_SKEW = 2.0  # the profile in [0, 1] is squared: narrow mostly, with wide pools
TRIBUTARY_POINTS = 4
TRIBUTARY_MAX_ANGLE_DEG = 40.0  # off the outward normal at the mouth
TRIBUTARY_TURN_DEG = 25.0  # per piece
TRIBUTARY_END_WIDTH = 0.6  # of its mouth's width
TRIBUTARY_TRIES = 20
MOUTH_SPACING_M = 40.0  # arc between two tributaries' mouths
SEAM_CLEARANCE_M = 15.0  # arc from the seam to a bridge
MOUTH_CLEARANCE_M = 15.0  # arc from a tributary's mouth to a bridge
BRIDGE_SPACING_M = 40.0  # arc between two bridges
DECK_CLEARANCE_M = 1.0  # from the deck (and its piers) to another reach's bank
DECK_THICKNESS_M = geometry.DECK_TOP - geometry.DECK_BOTTOM
FLY_UNDER_MIN_M = 2.5  # a deck bottom leaves 1 m of altitudes under it for the 0.5 m box
FLY_OVER_MAX_M = 13.5  # a deck top leaves 1 m of altitudes over it below the 15 m ceiling
# The longest side of a world raster an rgb env builds at its default 0.5 m a cell.
MAX_SPAN_M = math.sqrt(MAX_WORLD_CELLS) * 0.5 - 2 * WORLD_MARGIN_M


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Ranges (lo, hi), drawn uniformly per river (integers inclusive), and bounds.

    Attributes:
        loop_radius_m: the loop's mean radius R.
        loop_shape: depth of its lobes (harmonics 2 to 4 of the radius) as a fraction of R;
            0 is round.
        angle_jitter: each control point's angle is off by up to this fraction of the spacing.
        n_control_points: control points around the loop (at least 4 per meander wave).
        meander_amplitude_m: the meanders' peak radial amplitude A (drawn from the part of
            the range the loop's curvature budget allows; around the loop it fades by a random
            fraction toward one side).
        meander_waves: meander waves around the loop.
        width_m: the narrowest and widest point of every river.
        width_waves: the width profile's highest harmonic around the loop (fewer: smoother).
        tributaries: how many tributaries.
        tributary_length_m: a tributary's length (its control polygon's).
        tributary_width: a tributary's mouth width, as a fraction of the river's width there.
        bridges: how many bridges.
        bridge_deck_bottom_m: a deck's bottom above the water (its top is 1.5 m higher).
        height_m: the river's height y (the water level).
        min_bend_radius_m: the tightest bend the centreline may have (at least TURN_RADIUS_M).
        bank_margin_m: a bend's radius is also at least half the width plus this.
        reach_gap_m: the least bank-to-bank distance where the river comes back near itself.
        segment_length_m: the centreline's segment length (the file's `segment_length`).
        n_segments: if set, every river has exactly this many segments (its `segment_length`
            is its loop's length / n_segments), so a bank of rivers stacks into equal shapes.
        max_draws: draws per river before the generator gives up.
    """

    loop_radius_m: tuple[float, float] = (40.0, 70.0)
    loop_shape: tuple[float, float] = (0.0, 0.2)
    angle_jitter: float = 0.1
    n_control_points: tuple[int, int] = (32, 44)
    meander_amplitude_m: tuple[float, float] = (0.0, 12.0)
    meander_waves: tuple[int, int] = (3, 8)
    width_m: tuple[float, float] = (4.0, 14.0)
    width_waves: int = 3
    tributaries: tuple[int, int] = (0, 2)
    tributary_length_m: tuple[float, float] = (25.0, 50.0)
    tributary_width: tuple[float, float] = (0.4, 0.7)
    bridges: tuple[int, int] = (0, 2)
    bridge_deck_bottom_m: tuple[float, float] = (5.5, 7.0)
    height_m: tuple[float, float] = (0.0, 0.0)
    min_bend_radius_m: float = 8.0
    bank_margin_m: float = 1.5
    reach_gap_m: float = 4.0
    segment_length_m: float = 2.0
    n_segments: int | None = None
    max_draws: int = 200

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(f.default, tuple) and isinstance(value, list | tuple | np.ndarray):
                items = value.tolist() if isinstance(value, np.ndarray) else value
                object.__setattr__(self, f.name, tuple(items))
        _check_types(self)
        for f in dataclasses.fields(self):  # plain Python numbers (hashing, repr, JSON)
            kind = int if f.name in INT_FIELDS else float
            value = getattr(self, f.name)
            if value is not None:
                object.__setattr__(
                    self,
                    f.name,
                    tuple(kind(v) for v in value) if isinstance(value, tuple) else kind(value),
                )
        _check_config(self)


class GeneratorConfigError(ValueError):
    """A configuration that cannot make a river: the message names the field and its value."""

    def __init__(self, field: str, value: Any, problem: str):
        self.field, self.value, self.problem = field, value, problem
        super().__init__(f"GeneratorConfig.{field} = {_shown(value)}: {problem}")

    def __reduce__(self):
        return self.__class__, (self.field, self.value, self.problem)


def _shown(value: Any) -> str:
    return " ".join(repr(v) for v in value) if isinstance(value, tuple) else repr(value)


INT_FIELDS = (
    "n_control_points",
    "meander_waves",
    "width_waves",
    "tributaries",
    "bridges",
    "n_segments",
    "max_draws",
)


def _check_types(cfg: GeneratorConfig):
    """Each field a finite number (an int where counted) or a (lo, hi) pair with lo <= hi."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if value is None and f.name == "n_segments":
            continue
        pair = isinstance(f.default, tuple)
        items = value if pair and isinstance(value, tuple) else (value,)
        if pair and (not isinstance(value, tuple) or len(value) != 2):
            raise GeneratorConfigError(f.name, value, "expected a range (lo, hi) of two numbers")
        want_int = f.name in INT_FIELDS
        for v in items:
            number = isinstance(v, int | float | np.integer | np.floating)
            if not number or isinstance(v, bool | np.bool_):
                raise GeneratorConfigError(
                    f.name, value, "expected " + ("integers" if want_int else "numbers")
                )
            if want_int and not isinstance(v, int | np.integer):
                raise GeneratorConfigError(f.name, value, "expected integers (a count)")
            if not math.isfinite(float(v)):
                raise GeneratorConfigError(f.name, value, "must be finite (no NaN or infinity)")
        if pair and not value[0] <= value[1]:
            raise GeneratorConfigError(f.name, value, "the range is reversed: expected lo <= hi")


def _at_least(cfg, field: str, lo: float, why: str, index: int | None = 0, strict=False):
    value = getattr(cfg, field)
    v = value if index is None else value[index]
    if (v <= lo) if strict else (v < lo):
        where = "" if index is None else ("the low end " if index == 0 else "the high end ")
        raise GeneratorConfigError(
            field, value, f"{where}must be {'above' if strict else 'at least'} {lo:g}: {why}"
        )


def _at_most(cfg, field: str, hi: float, why: str, index: int | None = 1):
    value = getattr(cfg, field)
    v = value if index is None else value[index]
    if v > hi:
        where = "" if index is None else "the high end "
        raise GeneratorConfigError(field, value, f"{where}must be at most {hi:g}: {why}")


def _check_config(cfg: GeneratorConfig):
    """A `GeneratorConfigError` naming the first field that cannot make a river, in one line."""
    _at_least(cfg, "loop_radius_m", 0.0, "a loop needs a radius", strict=True)
    _at_least(cfg, "loop_shape", 0.0, "a lobe's depth is a fraction of the radius")
    _at_most(cfg, "loop_shape", MAX_LOOP_SHAPE, "deeper lobes pinch the loop")
    _at_least(cfg, "angle_jitter", 0.0, "a fraction of the spacing", index=None)
    _at_most(
        cfg,
        "angle_jitter",
        MAX_ANGLE_JITTER,
        "the control points must keep their angular order",
        index=None,
    )
    _at_least(cfg, "meander_waves", 1, "a meander has at least one wave")
    _at_least(
        cfg,
        "n_control_points",
        max(8, 4 * cfg.meander_waves[1]),
        f"at least 4 control points per meander wave (meander_waves goes up to "
        f"{cfg.meander_waves[1]}) and at least 8",
    )
    _at_most(cfg, "n_control_points", geometry.MAX_CONTROL_POINTS, "the loader's limit")
    _at_least(cfg, "meander_amplitude_m", 0.0, "an amplitude")
    _at_least(cfg, "width_m", MIN_GENERATED_WIDTH, "twice the drone's 0.5 m box")
    _at_least(cfg, "width_waves", 1, "the width profile's highest harmonic", index=None)
    _at_least(cfg, "tributaries", 0, "a count")
    _at_least(cfg, "tributary_length_m", 1.0, "a tributary needs some length")
    _at_least(cfg, "tributary_width", 0.05, "a fraction of the river's width", strict=False)
    _at_most(cfg, "tributary_width", 1.0, "a tributary is at most as wide as the river")
    _at_least(cfg, "bridges", 0, "a count")
    _at_least(
        cfg,
        "bridge_deck_bottom_m",
        FLY_UNDER_MIN_M,
        "the drone's 0.5 m box needs 1 m of altitudes under the deck above the 1 m floor",
    )
    _at_most(
        cfg,
        "bridge_deck_bottom_m",
        FLY_OVER_MAX_M - DECK_THICKNESS_M,
        f"the deck ({DECK_THICKNESS_M:g} m thick) must leave 1 m of altitudes over it "
        "below the 15 m ceiling",
    )
    _at_least(cfg, "height_m", -geometry.MAX_HEIGHT_M, "the loader's height limit")
    _at_most(cfg, "height_m", geometry.MAX_HEIGHT_M, "the loader's height limit")
    _at_least(
        cfg,
        "min_bend_radius_m",
        TURN_RADIUS_M,
        f"the drone's turning circle at 1 m and 10 degrees a step is {TURN_RADIUS_M:.2f} "
        "m, so a tighter bend is not flyable along its line",
        index=None,
    )
    _at_least(cfg, "bank_margin_m", 0.0, "a margin", index=None)
    _at_least(cfg, "reach_gap_m", 0.0, "a distance", index=None)
    _at_least(
        cfg,
        "segment_length_m",
        SEGMENT_LENGTH_RANGE_M[0],
        "the reference river's segments are 0.45 to 4.0 m",
        index=None,
    )
    _at_most(
        cfg,
        "segment_length_m",
        SEGMENT_LENGTH_RANGE_M[1],
        "the reference river's segments are 0.45 to 4.0 m",
        index=None,
    )
    if cfg.n_segments is not None:
        _at_least(cfg, "n_segments", geometry.MIN_SEGMENTS, "the loader's floor", index=None)
        _at_most(cfg, "n_segments", geometry.MAX_SEGMENTS, "the loader's limit", index=None)
    _at_least(cfg, "max_draws", 1, "at least one draw", index=None)
    # Whether the widest river fits the largest, roundest loop (else no draw can succeed).
    r_hi = cfg.loop_radius_m[1]
    if cfg.width_m[1] / 2 + cfg.bank_margin_m > r_hi:
        raise GeneratorConfigError(
            "width_m",
            cfg.width_m,
            f"the widest river is wider than the loop: a bend must keep a radius of half the "
            f"width + bank_margin_m = {cfg.width_m[1] / 2 + cfg.bank_margin_m:g} m, and the "
            f"largest loop (loop_radius_m up to {r_hi:g} m) leaves room for widths up to "
            f"{2 * (r_hi - cfg.bank_margin_m):.3g} m",
        )
    if cfg.min_bend_radius_m > r_hi:
        raise GeneratorConfigError(
            "loop_radius_m",
            cfg.loop_radius_m,
            f"even the largest loop bends tighter than min_bend_radius_m = "
            f"{cfg.min_bend_radius_m:g} m: expected loops of radius {cfg.min_bend_radius_m:g} m "
            "or more",
        )
    need = _bend_need(cfg)
    gentlest = _shape_curvature(r_hi, (cfg.loop_shape[0], 0.0, 0.0)) + (
        cfg.meander_amplitude_m[0] * cfg.meander_waves[0] ** 2 / r_hi**2
    )
    if gentlest * need > 1:
        raise GeneratorConfigError(
            "meander_amplitude_m",
            cfg.meander_amplitude_m,
            f"even the gentlest draw (radius {r_hi:g} m, lobes {cfg.loop_shape[0]:g}, "
            f"{cfg.meander_waves[0]} waves of {cfg.meander_amplitude_m[0]:g} m) bends with a "
            f"radius near {1 / gentlest:.3g} m, below the {need:.3g} m the widest river needs: "
            "lower the amplitude or the waves, or raise loop_radius_m",
        )
    if cfg.n_segments is not None:
        shortest, longest = _loop_length_bounds(cfg)
        lo_m, hi_m = SEGMENT_LENGTH_RANGE_M
        if shortest / cfg.n_segments > hi_m or longest / cfg.n_segments < lo_m:
            raise GeneratorConfigError(
                "n_segments",
                cfg.n_segments,
                f"the loops are {shortest:.0f} to {longest:.0f} m long, so their segments "
                f"would be {shortest / cfg.n_segments:.3g} to {longest / cfg.n_segments:.3g} m, "
                f"outside {lo_m:g} to {hi_m:g} m",
            )
    span = 2 * (
        r_hi * (1 + cfg.loop_shape[1])
        + cfg.meander_amplitude_m[1]
        + cfg.width_m[1] / 2
        + cfg.tributary_length_m[1]
    )
    if span > MAX_SPAN_M:
        raise GeneratorConfigError(
            "loop_radius_m",
            cfg.loop_radius_m,
            f"the largest river could span {span:.0f} m with its lobes, meanders and "
            f"tributaries, over the {MAX_SPAN_M:.0f} m an rgb env's world raster holds at its "
            f"default world_res 0.5 m (MAX_WORLD_CELLS with a {WORLD_MARGIN_M:g} m margin)",
        )


def _loop_length_bounds(cfg: GeneratorConfig) -> tuple[float, float]:
    """Bounds (m) on the loop's length: a loop around the disc of radius `R (1 - lobes)` is at
    least its circumference; `integral of |r| + |dr/dtheta|` bounds it above."""
    shortest = 2 * np.pi * cfg.loop_radius_m[0] * (1 - cfg.loop_shape[1])
    slope = cfg.loop_radius_m[1] * cfg.loop_shape[1] * LOBE_HARMONICS.max() + (
        cfg.meander_amplitude_m[1] * (cfg.meander_waves[1] + 1)
    )
    reach = cfg.loop_radius_m[1] * (1 + cfg.loop_shape[1]) + cfg.meander_amplitude_m[1]
    return float(shortest), float(2 * np.pi * (reach + slope))


def _bend_need(cfg: GeneratorConfig) -> float:
    """The construction's bound on the radius: what the widest river needs."""
    return max(cfg.min_bend_radius_m, cfg.width_m[1] / 2 + cfg.bank_margin_m)


LOBE_HARMONICS = np.array([2, 3, 4])


def _shape_curvature(radius: float, depths) -> float:
    """First-order peak curvature of `R (1 + sum_h a_h cos(h t + phi_h))` for the harmonics
    h = 2, 3, 4: `(1 + sum_h (h^2 - 1) a_h) / R`."""
    return (1 + float(np.dot(LOBE_HARMONICS**2 - 1, depths))) / radius


# ---------------------------------------------------------------------------------------------
# Curvature of the centreline spline


def spline_bend_radii(
    control_points: np.ndarray, per_span: int = SPLINE_SAMPLES_PER_SPAN
) -> tuple[np.ndarray, np.ndarray]:
    """(radii, widths) at `per_span` points of each span of the closed Catmull-Rom spline
    through `control_points` (M, 4) [x, y, z, width]: the radius of curvature of the
    centreline in (x, z) (the second derivative by a central difference of the first, exact
    within a span: the derivative of a cubic is a quadratic) and the width there."""
    ctrl = np.asarray(control_points, dtype=np.float64)[:, [0, 2, 3]]
    m = len(ctrl)
    h = 1e-4
    t = np.linspace(2 * h, 1 - 2 * h, per_span)
    u = (np.arange(m)[:, None] + t).ravel()
    value, d1 = geometry.catmull_rom_closed(ctrl, u)
    _, d_plus = geometry.catmull_rom_closed(ctrl, u + h)
    _, d_minus = geometry.catmull_rom_closed(ctrl, u - h)
    d2 = (d_plus - d_minus) / (2 * h)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    speed = np.hypot(d1[:, 0], d1[:, 1])
    with np.errstate(divide="ignore"):
        radii = np.where(cross != 0, speed**3 / np.abs(cross), np.inf)
    return radii, value[:, 2]


def bend_need(config: GeneratorConfig, widths: np.ndarray) -> np.ndarray:
    """The least radius a bend may have where the river is `widths` wide."""
    return np.maximum(config.min_bend_radius_m, widths / 2 + config.bank_margin_m)


# ---------------------------------------------------------------------------------------------
# Drawing


class _Redraw(Exception):
    """This draw fails a bound; `kind` says which (for the message when every draw fails)."""

    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind, self.detail = kind, detail


HINTS = {
    "bend": "lower meander_amplitude_m, loop_shape, angle_jitter or width_m, or raise "
    "loop_radius_m",
    "reaches": "lower meander_amplitude_m or reach_gap_m, or raise loop_radius_m",
    "loader": "lower meander_amplitude_m, loop_shape or width_m",
    "segments": "change n_segments to suit loop_radius_m (segments of 0.5 to 4 m)",
    "tributaries": "lower tributaries (its low end), tributary_length_m or tributary_width",
    "bridges": "lower bridges (its low end)",
}


def _round(a) -> list:
    """Millimetres (so the file and the table agree exactly), -0.0 written as 0.0."""
    return (np.round(np.asarray(a, dtype=np.float64), 3) + 0.0).tolist()


def _draw_loop(rng: np.random.Generator, cfg: GeneratorConfig) -> np.ndarray:
    """(M, 4) control points [x, y, z, width] of one draw of the loop (checked for bends)."""
    radius = rng.uniform(*cfg.loop_radius_m)
    m = int(rng.integers(cfg.n_control_points[0], cfg.n_control_points[1] + 1))
    depth = rng.uniform(*cfg.loop_shape)
    depths = depth * rng.dirichlet(np.ones(len(LOBE_HARMONICS)))
    phases = rng.uniform(0, 2 * np.pi, len(LOBE_HARMONICS))
    phi_m, phi_fade, turn = rng.uniform(0, 2 * np.pi, 3)
    fade = rng.uniform()
    mirror = 1.0 if rng.uniform() < 0.5 else -1.0
    waves = int(rng.integers(cfg.meander_waves[0], cfg.meander_waves[1] + 1))
    budget = 1 / _bend_need(cfg) - _shape_curvature(radius, depths)
    amp_max = min(cfg.meander_amplitude_m[1], budget * radius**2 / waves**2)
    theta = 2 * np.pi * (np.arange(m) + rng.uniform(-cfg.angle_jitter, cfg.angle_jitter, m)) / m
    coef = rng.normal(size=(2, cfg.width_waves)) / np.arange(1, cfg.width_waves + 1)
    height = rng.uniform(*cfg.height_m)
    if amp_max < cfg.meander_amplitude_m[0]:
        raise _Redraw(
            "bend",
            f"a loop of radius {radius:.3g} m with lobes {depth:.3g} leaves "
            f"room for meanders of {max(amp_max, 0):.3g} m, below meander_amplitude_m",
        )
    amp = rng.uniform(cfg.meander_amplitude_m[0], amp_max)
    lobes = np.cos(np.multiply.outer(theta, LOBE_HARMONICS) + phases) @ depths
    envelope = 1 - fade * (1 + np.cos(theta - phi_fade)) / 2
    r = radius * (1 + lobes) + amp * envelope * np.sin(waves * theta + phi_m)
    angle = turn + mirror * theta
    # The width profile: a random Fourier series around the loop, scaled to span width_m.
    grid = np.linspace(0, 2 * np.pi, 720, endpoint=False)

    def profile(t):
        h = np.arange(1, cfg.width_waves + 1)
        return (
            coef[0] * np.cos(np.multiply.outer(t, h)) + coef[1] * np.sin(np.multiply.outer(t, h))
        ).sum(-1)

    g = profile(grid)
    lo, hi = cfg.width_m
    unit = (profile(theta) - g.min()) / max(g.max() - g.min(), 1e-12)
    width = lo + (hi - lo) * unit**WIDTH_SKEW
    ctrl = np.stack([r * np.cos(angle), np.full(m, height), r * np.sin(angle), width], axis=1)
    ctrl = np.asarray(_round(ctrl))
    radii, widths = spline_bend_radii(ctrl)
    slack = radii / bend_need(cfg, widths)
    k = int(np.argmin(slack))
    if slack[k] < 1:
        raise _Redraw(
            "bend",
            f"the tightest bend, {radii[k]:.3g} m where the river is "
            f"{widths[k]:.3g} m wide, is below {bend_need(cfg, widths[k]):.3g} m",
        )
    return ctrl


def _arc_gap(arclength: np.ndarray, i, j) -> np.ndarray:
    """Arc distance (m) between centreline points i and j, the shorter way around the loop."""
    d = np.abs(arclength[i] - arclength[j])
    return np.minimum(d, arclength[-1] - d)


def _check_reaches(river: River, gap: float):
    """A `_Redraw` where two reaches (points more than half a turn of a circle through them
    apart along the river) come closer than `gap` bank to bank."""
    n = river.n_segments
    p, w = river.points[:n, [0, 2]], river.widths[:n]
    for start in range(0, n, 512):
        i = np.arange(start, min(start + 512, n))[:, None]
        j = np.arange(n)[None, :]
        need = (w[i] + w[j]) / 2 + gap
        dist = np.hypot(*(p[i] - p[j]).transpose(2, 0, 1))
        bad = (dist < need) & (_arc_gap(river.arclength, i, j) > np.pi / 2 * need)
        if bad.any():
            a, b = np.argwhere(bad)[0]
            raise _Redraw(
                "reaches",
                f"the reaches at centreline points {start + a} and {b} "
                f"are {dist[a, b] - need[a, b] + gap:.3g} m apart bank to bank, below "
                f"reach_gap_m = {gap:g}",
            )


def _outward(river: River) -> float:
    """+1 when the right normal points out of the loop (it runs anticlockwise in (x, z))."""
    q = river.points[:-1, [0, 2]]
    area = np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]) / 2
    return 1.0 if area > 0 else -1.0


def _place_tributaries(
    rng: np.random.Generator, cfg: GeneratorConfig, river: River
) -> tuple[list[np.ndarray], list[int]]:
    """Tributaries as (K, 3) [x, z, width] rows in the river's local coordinates, and the
    centreline points of their mouths."""
    count = int(rng.integers(cfg.tributaries[0], cfg.tributaries[1] + 1))
    n = river.n_segments
    p, w = river.points[:, [0, 2]], river.widths
    out_sign = _outward(river)
    a, b = p[:-1], p[1:]
    placed, mouths, lines = [], [], []
    max_angle = np.radians(TRIBUTARY_MAX_ANGLE_DEG)
    for _ in range(count):
        for _ in range(TRIBUTARY_TRIES):
            i = int(rng.integers(0, n))
            length = rng.uniform(*cfg.tributary_length_m)
            frac = rng.uniform(*cfg.tributary_width)
            turns = rng.uniform(-1, 1, TRIBUTARY_POINTS - 1) * np.radians(TRIBUTARY_TURN_DEG)
            turns[0] = rng.uniform(-1, 1) * max_angle
            if mouths and _arc_gap(river.arclength, i, np.asarray(mouths)).min() < (
                MOUTH_SPACING_M
            ):
                continue
            normal = out_sign * river.normals[i, [0, 2]]
            heading = np.arctan2(normal[1], normal[0]) + np.cumsum(turns)
            steps = (
                length
                / (TRIBUTARY_POINTS - 1)
                * np.stack([np.cos(heading), np.sin(heading)], axis=1)
            )
            xz = p[i] + np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
            mouth_w = max(frac * w[i], MIN_GENERATED_WIDTH)
            tw = np.maximum(
                mouth_w * np.linspace(1, TRIBUTARY_END_WIDTH, TRIBUTARY_POINTS), MIN_GENERATED_WIDTH
            )
            rows = np.concatenate([xz, tw[:, None]], axis=1)
            line = geometry.catmull_rom_open(rows)
            along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line[:, :2], axis=0).T))])
            mouth_zone = (w[i] / 2 + mouth_w / 2 + cfg.reach_gap_m) / np.cos(max_angle) + 1.0
            far = line[along > mouth_zone]
            half = far[:, 2] / 2
            cutoff = float(half.max()) + cfg.reach_gap_m + 1.0 if len(far) else 0.0
            clear = geometry.segment_clearance(far[:, :2], a, b, w[:-1] / 2, w[1:] / 2, cutoff)
            ok = len(far) > 0 and bool((clear - half >= cfg.reach_gap_m).all())
            for other in lines if ok else ():
                oc = geometry.segment_clearance(
                    line[:, :2],
                    other[:-1, :2],
                    other[1:, :2],
                    other[:-1, 2] / 2,
                    other[1:, 2] / 2,
                    cutoff,
                )
                ok = ok and bool((oc - line[:, 2] / 2 >= cfg.reach_gap_m).all())
            if ok:
                placed.append(rows)
                mouths.append(i)
                lines.append(line)
                break
    if len(placed) < cfg.tributaries[0]:
        raise _Redraw(
            "tributaries", f"only {len(placed)} of tributaries = {cfg.tributaries} found room"
        )
    return placed, mouths


def _deck_clear(river: River, radii: np.ndarray, i: int) -> bool:
    """Whether a default deck at centreline point i stays outside the bend (the river bends,
    `radii` being `geometry.bend_radii`, no tighter than the deck's half length + 1 m within its
    reach) and clear of other reaches."""
    n = river.n_segments
    p, w, s = river.points[:n, [0, 2]], river.widths[:n], river.arclength
    half_a = w[i] / 2 + geometry.DECK_OVERHANG
    half_b = geometry.DECK_WIDTH / 2
    near = _arc_gap(s, i, np.arange(n)) <= half_a + half_b
    if radii[:n][near].min() < half_a + 1.0:
        return False
    across = river.normals[i, [0, 2]]
    along = np.array([across[1], -across[0]])
    rel = p - p[i]
    da = np.maximum(np.abs(rel @ across) - half_a, 0)
    db = np.maximum(np.abs(rel @ along) - half_b, 0)
    margin = np.hypot(da, db) - w / 2
    window = np.pi / 2 * (half_b + np.maximum(w, w[i]) / 2 + DECK_CLEARANCE_M)
    other = _arc_gap(s, i, np.arange(n)) > window
    return bool((margin[other] >= DECK_CLEARANCE_M).all())


def _place_bridges(
    rng: np.random.Generator, cfg: GeneratorConfig, river: River, mouths: list[int]
) -> list[dict]:
    count = int(rng.integers(cfg.bridges[0], cfg.bridges[1] + 1))
    n = river.n_segments
    s = river.arclength
    chosen: list[int] = []
    radii = geometry.bend_radii(river.points)
    if count:
        for i in rng.permutation(n).tolist():
            if len(chosen) == count:
                break
            if not SEAM_CLEARANCE_M <= s[i] <= river.length - SEAM_CLEARANCE_M:
                continue
            if mouths and _arc_gap(s, i, np.asarray(mouths)).min() < MOUTH_CLEARANCE_M:
                continue
            if chosen and _arc_gap(s, i, np.asarray(chosen)).min() < BRIDGE_SPACING_M:
                continue
            if _deck_clear(river, radii, i):
                chosen.append(i)
    if len(chosen) < cfg.bridges[0]:
        raise _Redraw(
            "bridges",
            f"only {len(chosen)} of bridges = {cfg.bridges} found a straight enough reach",
        )
    bottoms = rng.uniform(*cfg.bridge_deck_bottom_m, len(chosen))
    return [
        {
            "index": int(i),
            "deck_bottom": round(float(b), 2),
            "deck_top": round(float(b) + DECK_THICKNESS_M, 2),
        }
        for i, b in sorted(zip(chosen, bottoms, strict=True))
    ]


def _loop_length(ctrl: np.ndarray, dense_per_span: int = 256) -> float:
    """The loop's horizontal length as the loader measures it (`river_from_control_points`:
    the spline at `dense_per_span` points a span)."""
    u = np.linspace(0.0, len(ctrl), len(ctrl) * dense_per_span + 1)
    v, _ = geometry.catmull_rom_closed(ctrl, u)
    return float(np.sum(np.hypot(*np.diff(v[:, [0, 2]], axis=0).T)))


def generate(seed: int, config: GeneratorConfig | None = None) -> tuple[dict[str, Any], River]:
    """Both at once: the river file dict of river `seed` and its `River` table (the loader's
    table of that dict), as `generate_river_data` and `generate_river` give them."""
    cfg = GeneratorConfig() if config is None else config
    if not isinstance(cfg, GeneratorConfig):
        raise TypeError(f"config must be a GeneratorConfig, got {type(cfg).__name__}")
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool | np.bool_) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a non-negative integer")
    loop_ss, trib_ss, bridge_ss = np.random.SeedSequence(int(seed)).spawn(3)
    loop_rng, trib_rng, bridge_rng = (
        np.random.default_rng(s) for s in (loop_ss, trib_ss, bridge_ss)
    )
    source = f"generated river (seed {seed})"
    failures: collections.Counter = collections.Counter()
    last: dict[str, str] = {}
    for _ in range(cfg.max_draws):
        try:
            ctrl = _draw_loop(loop_rng, cfg)
            seg = cfg.segment_length_m
            if cfg.n_segments is not None:
                seg = _loop_length(ctrl) / cfg.n_segments
                if not SEGMENT_LENGTH_RANGE_M[0] <= seg <= SEGMENT_LENGTH_RANGE_M[1]:
                    raise _Redraw(
                        "segments",
                        f"n_segments = {cfg.n_segments} cuts a "
                        f"{seg * cfg.n_segments:.0f} m loop into {seg:.3g} m segments",
                    )
            data = {
                "name": f"generated-{seed}",
                "description": describe(seed, cfg),
                "segment_length": seg,
                "control_points": ctrl.tolist(),
            }
            try:
                plain = geometry.river_from_dict(data, source=source)
            except RiverFileError as e:
                raise _Redraw("loader", e.problem) from None
            _check_reaches(plain, cfg.reach_gap_m)
            tribs, mouths = _place_tributaries(trib_rng, cfg, plain)
            bridges = _place_bridges(bridge_rng, cfg, plain, mouths)
        except _Redraw as e:
            failures[e.kind] += 1
            last[e.kind] = e.detail
            continue
        shift = plain.origin[[0, 2]]
        data["tributaries"] = [
            {"control_points": _round(t + np.array([*shift, 0.0]))} for t in tribs
        ]
        data["bridges"] = bridges
        river = geometry.river_from_dict(data, source=source)
        if cfg.n_segments is not None and river.n_segments != cfg.n_segments:
            raise AssertionError(f"{source}: {river.n_segments} segments, not {cfg.n_segments}")
        return data, dataclasses.replace(river, name=geometry.content_name(data))
    kind, times = failures.most_common(1)[0]
    raise ValueError(
        f"GeneratorConfig: no river met the bounds in max_draws = {cfg.max_draws} draws from "
        f"seed {seed} ({times} failed on {kind}, e.g. {last[kind]}): {HINTS[kind]}"
    )


def generate_river_data(seed: int, config: GeneratorConfig | None = None) -> dict[str, Any]:
    """The river file dict (our JSON format) of river `seed` under `config` (the default
    `GeneratorConfig()` when None). A `ValueError` in one line for a bad seed, or when no draw
    meets the bounds in `config.max_draws` draws (naming the fields to change)."""
    return generate(seed, config)[0]


def generate_river(seed: int, config: GeneratorConfig | None = None) -> River:
    """The `River` table of river `seed` (`generate_river_data`'s dict through the loader),
    named by its content as `load_river` names the file it makes."""
    return generate(seed, config)[1]


def describe(seed: int, config: GeneratorConfig) -> str:
    """The command line that writes this river: its `description` in the file."""
    return "generated: python -m synjax.envs.river.generate " + " ".join(
        [f"--seed {seed}", *_override_flags(config)]
    )


def _override_flags(config: GeneratorConfig) -> list[str]:
    flags = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if value != f.default:
            flags.append(f"--{f.name.replace('_', '-')} {_shown(value)}")
    return flags


# ---------------------------------------------------------------------------------------------
# Files, pictures and the command line


def river_file_text(data: dict[str, Any]) -> str:
    """JSON with each row of numbers on one line, as the shipped river files are written."""
    text = json.dumps(data, indent=2)
    rows = re.sub(
        r"\[\s+([-+0-9.eE,\s]+?)\s+\]",
        lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]",
        text,
    )
    return rows + "\n"


def write_river_file(data: dict[str, Any], path: str | Path) -> Path:
    """Write a river file atomically (a temporary file beside it, then renamed over it)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(river_file_text(data))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def draw_rivers(
    rivers: list[River],
    titles: list[str],
    path: str | Path,
    columns: int = 4,
    world_res: float = 1.0,
    dpi: int = 110,
) -> Path:
    """Top-down maps (`render_topdown`) of `rivers` in a grid, saved atomically to `path`."""
    from matplotlib.figure import Figure

    from synjax.envs.river.env import RiverEnv
    from synjax.envs.river.render import render_topdown

    columns = min(columns, len(rivers))
    rows = -(-len(rivers) // columns)
    fig = Figure(figsize=(4.2 * columns, 4.4 * rows))
    axes = np.asarray(fig.subplots(rows, columns, squeeze=False)).ravel()
    for ax, river, title in zip(axes, rivers, titles, strict=False):
        render_topdown(RiverEnv(river, world_res=world_res), ax=ax, title=title)
        ax.title.set_fontsize(9)
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_fontsize(7)
        ax.yaxis.label.set_fontsize(7)
    for ax in axes[len(rivers) :]:
        ax.set_axis_off()
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def title_of(seed: int, river: River) -> str:
    """A map's title: the seed, the loop's length and N, the tributaries and bridges."""
    t, b = len(river.tributaries), len(river.bridges)
    return (
        f"seed {seed}: {river.length:.0f} m, N = {river.n_segments}, {t} tributar"
        f"{'y' if t == 1 else 'ies'}, {b} bridge{'' if b == 1 else 's'}"
    )


MAX_GRID = 48  # maps in one picture
GRID_DPI = 64  # a grid of 12 maps is about 1 MB


class _Parser(argparse.ArgumentParser):
    """Errors as one line `error: ...` on stderr and exit status 2 (no usage block)."""

    def error(self, message):
        self.exit(2, f"error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="python -m synjax.envs.river.generate",
        description="Write a generated river file (our JSON format) and its picture.",
    )
    ap.add_argument("--seed", type=int, default=0, help="the river's seed (default 0)")
    ap.add_argument("--out", default=None, help="the river file to write (.json)")
    ap.add_argument("--picture", default=None, help="a top-down map to write (.png)")
    ap.add_argument(
        "--grid",
        type=int,
        default=None,
        help="with --picture: draw the rivers of this many seeds from --seed on",
    )
    ap.add_argument("--overwrite", action="store_true", help="replace existing files")
    for f in dataclasses.fields(GeneratorConfig):
        flag = f"--{f.name.replace('_', '-')}"
        kind = int if f.name in INT_FIELDS else float
        if isinstance(f.default, tuple):
            ap.add_argument(
                flag,
                type=kind,
                nargs=2,
                metavar=("LO", "HI"),
                default=None,
                help=f"range (default {f.default[0]} {f.default[1]})",
            )
        else:
            ap.add_argument(flag, type=kind, default=None, help=f"default {f.default}")
    return ap


def _out_problem(flag: str, path: str, overwrite: bool) -> str | None:
    p = Path(path)
    if p.is_dir():
        return f"{flag} {path}: is a directory, expected a file path"
    if p.exists() and not overwrite:
        return f"{flag} {path}: exists (pass --overwrite to replace it)"
    if not p.parent.is_dir():
        return f"{flag} {path}: the directory {p.parent} does not exist"
    if not os.access(p.parent, os.W_OK | os.X_OK):
        return f"{flag} {path}: cannot write in {p.parent} (permission denied)"
    return None


def main(argv: list[str] | None = None) -> int:
    """Write `--out` and / or `--picture`; 0, or 2 with one line `error: ...` on stderr."""
    a = _parser().parse_args(argv)

    def fail(message: str) -> int:
        print(f"error: {message}", file=sys.stderr)
        return 2

    if a.out is None and a.picture is None:
        return fail("nothing to write: give --out r.json and / or --picture r.png")
    if a.grid is not None and (
        a.picture is None or a.out is not None or not 1 <= a.grid <= MAX_GRID
    ):
        return fail(
            f"--grid {a.grid}: expected a count of 1 to {MAX_GRID}, with --picture and "
            "without --out"
        )
    if a.seed < 0:
        return fail(f"--seed {a.seed}: expected a non-negative integer")
    for flag, path in (("--out", a.out), ("--picture", a.picture)):
        problem = path and _out_problem(flag, path, a.overwrite)
        if problem:
            return fail(problem)
    overrides = {
        f.name: getattr(a, f.name)
        for f in dataclasses.fields(GeneratorConfig)
        if getattr(a, f.name) is not None
    }
    try:
        config = GeneratorConfig(**overrides)
        seeds = range(a.seed, a.seed + (a.grid or 1))
        made = [generate(s, config) for s in seeds]
    except GeneratorConfigError as e:
        return fail(f"--{e.field.replace('_', '-')} {_shown(e.value)}: {e.problem}")
    except ValueError as e:  # no draw met the bounds
        return fail(str(e))
    if a.out is not None:
        write_river_file(made[0][0], a.out)
        river = made[0][1]
        print(f"{a.out}: {title_of(a.seed, river)} (River[{river.name}])")
    if a.picture is not None:
        draw_rivers(
            [r for _, r in made],
            [title_of(s, r) for s, (_, r) in zip(seeds, made, strict=True)],
            a.picture,
            columns=4 if a.grid else 1,
            world_res=1.0 if a.grid else 0.5,
            dpi=GRID_DPI if a.grid else 110,
        )
        print(f"{a.picture}: {len(made)} river{'s' if len(made) > 1 else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
