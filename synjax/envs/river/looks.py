"""Randomized looks: per-episode appearance of the River camera (colours, light, fog, grading,
pixel noise, camera pitch, height and field of view), drawn at each reset from ranges in the
env params (`synjax.make("River-v0", randomize=True)`). Spec: docs/environments.md
("Randomized looks").
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

VFOV_DEG = 60.0  # the canonical camera's (render.py)


@struct.dataclass
class Look:
    """One draw of the appearance (float32 scalars unless said; identity = the canonical look).

    Attributes:
        water_rgb, bank_rgb, grass_rgb, sky_rgb, fog_rgb: (3,) per-channel factors of the
            water's, the banks' (land near the water), the rest of the land's, the sky's and
            the fog's colours.
        light: factor of the lit scene (land, water, bridges; not the sky).
        fog_dist: metres of the exponential fog (canonical 110).
        brightness, contrast, gamma: the final grading, `((c ** gamma) - 0.5) * contrast + 0.5
            + brightness` on colours in [0, 1].
        noise: standard deviation of the uniform pixel noise (fraction of full scale).
        noise_seed: uint32, the noise pattern.
        pitch_deg: added to the camera's 20 degree pitch (positive: further down).
        fov_deg: the vertical field of view (canonical 60).
        height_m: added to the camera's height (m).
    """

    water_rgb: Any
    bank_rgb: Any
    grass_rgb: Any
    sky_rgb: Any
    fog_rgb: Any
    light: Any
    fog_dist: Any
    brightness: Any
    contrast: Any
    gamma: Any
    noise: Any
    noise_seed: Any
    pitch_deg: Any
    fov_deg: Any
    height_m: Any


# Each drawn field: its canonical value, its default range (low, high; a colour's per
# channel), and the widest range allowed (beyond it the picture stops being a camera's: black,
# inverted, the camera under the water or facing the sky).
FIELDS: dict[str, tuple[float, tuple[float, float], tuple[float, float]]] = {
    "water_rgb": (1.0, (0.6, 1.4), (0.0, 4.0)),
    "bank_rgb": (1.0, (0.7, 1.3), (0.0, 4.0)),
    "grass_rgb": (1.0, (0.6, 1.4), (0.0, 4.0)),
    "sky_rgb": (1.0, (0.75, 1.2), (0.0, 4.0)),
    "fog_rgb": (1.0, (0.8, 1.15), (0.0, 4.0)),
    "light": (1.0, (0.7, 1.3), (0.0, 4.0)),
    "fog_dist": (110.0, (50.0, 300.0), (1.0, 1e6)),
    "brightness": (0.0, (-0.08, 0.08), (-1.0, 1.0)),
    "contrast": (1.0, (0.75, 1.25), (0.0, 4.0)),
    "gamma": (1.0, (0.75, 1.3), (0.1, 10.0)),
    "noise": (0.0, (0.0, 0.04), (0.0, 1.0)),
    "pitch_deg": (0.0, (-5.0, 5.0), (-20.0, 20.0)),
    "fov_deg": (VFOV_DEG, (54.0, 66.0), (20.0, 120.0)),
    "height_m": (0.0, (-0.5, 0.5), (-0.9, 5.0)),
}
COLOUR_FIELDS = ("water_rgb", "bank_rgb", "grass_rgb", "sky_rgb", "fog_rgb")


@struct.dataclass
class LookRanges:
    """The ranges a reset draws a `Look` from: float32 (2,) [low, high] per field (traced, so
    one compiled program serves any ranges). `look_ranges` builds and checks them."""

    water_rgb: Any
    bank_rgb: Any
    grass_rgb: Any
    sky_rgb: Any
    fog_rgb: Any
    light: Any
    fog_dist: Any
    brightness: Any
    contrast: Any
    gamma: Any
    noise: Any
    pitch_deg: Any
    fov_deg: Any
    height_m: Any


def look_ranges(overrides: dict[str, Any] | None = None) -> LookRanges:
    """`LookRanges` of the defaults with `overrides` ({field: (low, high)} or a number for a
    fixed value), each checked: one error naming the field and what was expected."""
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(FIELDS))
    if unknown:
        raise ValueError(f"unknown look field(s) {unknown}; expected some of {sorted(FIELDS)}")
    ranges = {}
    for name, (_, default, (lo_limit, hi_limit)) in FIELDS.items():
        value = overrides.get(name, default)
        try:
            pair = (float(value), float(value)) if np.ndim(value) == 0 else tuple(map(float, value))
        except (TypeError, ValueError):
            pair = ()
        if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
            raise ValueError(f"look {name} = {value!r}: expected (low, high), finite numbers")
        if pair[0] > pair[1]:
            raise ValueError(f"look {name} = {value!r}: low is above high (reversed range)")
        if pair[0] < lo_limit or pair[1] > hi_limit:
            raise ValueError(
                f"look {name} = {value!r}: expected a range within [{lo_limit:g}, {hi_limit:g}]"
            )
        ranges[name] = np.asarray(pair, np.float32)
    return LookRanges(**ranges)


def draw_look(key: jax.Array, ranges: LookRanges) -> Look:
    """A `Look` drawn uniformly within `ranges` (each colour channel on its own).

    Each field has a key of its own (a split of `key`); the fields are drawn in one batched
    call, three values a key, a scalar field keeping the first (threefry's values of a key do
    not depend on how many are drawn, so these are the draws of one call a field)."""
    names = list(FIELDS)
    keys = jax.random.split(key, len(names) + 1)
    bounds = jnp.stack([jnp.asarray(getattr(ranges, name), jnp.float32) for name in names])
    draws = jax.vmap(lambda k, lo, hi: jax.random.uniform(k, (3,), minval=lo, maxval=hi))(
        keys[:-1], bounds[:, 0], bounds[:, 1]
    )
    values = {
        name: draws[i] if name in COLOUR_FIELDS else draws[i, 0] for i, name in enumerate(names)
    }
    values["noise_seed"] = jax.random.bits(keys[-1], (), jnp.uint32)
    return Look(**values)


def identity_look() -> Look:
    """The canonical look as a `Look` (renders as the canonical camera, to float rounding)."""
    values = {
        name: jnp.full((3,) if name in COLOUR_FIELDS else (), canonical, jnp.float32)
        for name, (canonical, _, _) in FIELDS.items()
    }
    return Look(**values, noise_seed=jnp.uint32(0))
