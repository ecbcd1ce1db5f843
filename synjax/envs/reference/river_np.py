"""An independent NumPy River rule set, one env at a time, for step-by-step equivalence tests.

Written from ../shared/spec/river.md ("Agent and actions", "Step, in this order", "Progress
bookkeeping") plus the JAX env's design choices (docs/environments.md); it shares no code with
`synjax.envs.river` but its input geometry. Positions are the river's local coordinates,
`alt` is metres above `y_water`; float64, with the pose rounded to float32 after every move.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from synjax.envs.river import geometry

# `step`'s event codes
EVENT_NONE = 0
EVENT_BRIDGE = 1
EVENT_IDLE = 2
EVENT_OUT_OF_VOLUME = 3
EVENT_HEADING = 4
EVENT_NO_PROGRESS = 5
EVENT_LAP = 6

ALT_MIN = 1.0  # m above y_water, strict
ALT_MAX = 15.0  # m above y_water, strict
IDLE_LIMIT = 50  # the counter may reach 50; 51 ends the episode
HEADING_LIMIT = 75.0  # deg: max angle between the heading and the river line
SEAM_SPAN = 100  # index span beyond which a progress update is a seam crossing
LAP_REWARD = 10.0  # a full lap sums to this
FAIL_REWARD = -1.0
DRONE_HALF = 0.25  # m, half-size of the drone's collision box (all three axes)

ALT_STEP = 1.0  # m
YAW_STEP = 10.0  # deg
FORWARD_STEP = 1.0  # m
SIDE_STEP = 0.5  # m


@dataclasses.dataclass
class RiverStateNP:
    """One episode's rule state: pose (m, deg; float32 values), `visited` (N,) bool per
    segment, the last recorded progress pair and the idle counter."""

    x: float
    z: float
    alt: float
    yaw: float
    visited: np.ndarray
    progressed: bool = False
    last_pair: tuple[int, int] = (0, 0)
    idle: int = 0


def _f32(v: float) -> float:
    """Round to float32."""
    return float(np.float32(v))


def in_polygon(x: float, z: float, polygon: np.ndarray) -> bool:
    """Even-odd rule with a ray toward +x."""
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    crosses = (a[:, 1] > z) != (b[:, 1] > z)
    a, b = a[crosses], b[crosses]
    x_cross = a[:, 0] + (z - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(x < x_cross) % 2)


def box_overlap(
    x: float, y: float, z: float, yaw: float, box: Sequence[float], half: float = DRONE_HALF
) -> bool:
    """Whether the drone's box (centre (x, y, z), half-size `half` m, turned by `yaw` deg)
    overlaps a bridge box row `cx, cy, cz, half_a, half_y, half_b, ux, uz, ...`, by the
    separating axis test (vertical, drone forward/right, box a = (ux, uz), b = (uz, -ux))."""
    cx, cy, cz, ha, hy, hb, ux, uz = (float(v) for v in box[:8])
    if abs(y - cy) > half + hy:
        return False
    r = math.radians(yaw)
    fwd = (math.sin(r), math.cos(r))
    right = (math.cos(r), -math.sin(r))
    a = (ux, uz)
    b = (uz, -ux)
    d = (x - cx, z - cz)

    def dot(p, q):
        return p[0] * q[0] + p[1] * q[1]

    for axis in (fwd, right, a, b):
        r_drone = half * abs(dot(fwd, axis)) + half * abs(dot(right, axis))
        r_box = ha * abs(dot(a, axis)) + hb * abs(dot(b, axis))
        if abs(dot(d, axis)) > r_drone + r_box:
            return False
    return True


class RiverNP:
    """The River rules for one episode at a time (no rendering, no reset sampling).

    `boxes`: (B, 10) bridge box rows; None: `geometry.bridge_boxes(river)`.
    """

    def __init__(self, river, boxes: np.ndarray | None = None):
        if boxes is None:
            boxes = geometry.bridge_boxes(river)
        self.river = river
        self.boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 10)
        self.n = int(len(river.points) - 1)  # N segments, N + 1 points
        self.points_xz = np.asarray(river.points, dtype=np.float64)[:, [0, 2]]
        t = np.asarray(river.tangents, dtype=np.float64)[:, [0, 2]]
        self.tangents_xz = t / np.linalg.norm(t, axis=1, keepdims=True)
        self.polygon = np.asarray(river.polygon, dtype=np.float64)
        self.y_water = float(river.y_water)
        self.state: RiverStateNP | None = None

    def set_state(
        self,
        x: float,
        z: float,
        alt: float,
        yaw: float,
        visited: np.ndarray | None = None,
        progressed: bool = False,
        last_pair: tuple[int, int] = (0, 0),
        idle: int = 0,
    ) -> RiverStateNP:
        """Set the full rule state (pose rounded to float32; yaw taken mod 360)."""
        if visited is None:
            visited = np.zeros(self.n, dtype=bool)
        visited = np.array(visited, dtype=bool).reshape(-1)
        if visited.shape != (self.n,):
            raise ValueError(f"visited must have {self.n} entries, got {visited.shape}")
        self.state = RiverStateNP(
            x=_f32(x),
            z=_f32(z),
            alt=_f32(alt),
            yaw=self._wrap_yaw(yaw),
            visited=visited,
            progressed=bool(progressed),
            last_pair=(int(last_pair[0]), int(last_pair[1])),
            idle=int(idle),
        )
        return self.state

    @staticmethod
    def _wrap_yaw(yaw: float) -> float:
        """yaw mod 360, rounded to float32 (a float32 of exactly 360 folds back to 0)."""
        y = _f32(float(yaw) % 360.0)
        return 0.0 if y >= 360.0 else y

    def in_volume(self, x: float, z: float, alt: float) -> bool:
        """`1 < alt < 15` and (x, z) inside the river polygon."""
        return ALT_MIN < alt < ALT_MAX and in_polygon(x, z, self.polygon)

    def hits_bridge(self, x: float, z: float, alt: float, yaw: float) -> bool:
        """Whether the drone's 0.5 m box at this pose overlaps any bridge box."""
        y = self.y_water + alt
        return any(box_overlap(x, y, z, yaw, box) for box in self.boxes)

    def nearest_pair(self, x: float, z: float) -> tuple[int, int]:
        """The two nearest centreline points in (x, z), ties to the lower index."""
        d2 = (self.points_xz[:, 0] - x) ** 2 + (self.points_xz[:, 1] - z) ** 2
        i1 = int(np.argmin(d2))
        d2[i1] = np.inf
        i2 = int(np.argmin(d2))
        return i1, i2

    def heading_angle(self, yaw: float, pair: tuple[int, int]) -> float:
        """Angle (deg, [0, 90]) between the heading and the river line (the two tangents'
        mean) at `pair`."""
        i1, i2 = pair
        line = self.tangents_xz[i1] + self.tangents_xz[i2]
        norm = float(np.hypot(line[0], line[1]))
        if norm == 0.0:  # opposite tangents: no river line; counts as perpendicular
            return 90.0
        line = line / norm
        r = math.radians(yaw)
        c = abs(math.sin(r) * line[0] + math.cos(r) * line[1])
        return math.degrees(math.acos(min(1.0, c)))

    def progress_segments(
        self, pair: tuple[int, int], progressed: bool, last_pair: tuple[int, int]
    ) -> list[int]:
        """The segments a recorded progress at adjacent `pair` marks (spec, "Progress
        bookkeeping")."""
        if not progressed:
            return [min(pair)]
        idx = (*last_pair, *pair)
        lo, hi = min(idx), max(idx)
        if hi - lo > SEAM_SPAN:
            return list(range(0, lo + 1)) + list(range(hi - 1, self.n))
        return list(range(lo, hi))

    def step(self, action: Sequence[int]) -> tuple[float, bool, int, dict]:
        """One step of 4 branches in {0, 1, 2}: `(reward, terminated, event, info)`.

        info: `new_segments`, `pair`, `adjacent`, `hit`, `out`, `heading_angle` (None when
        not adjacent), `marked`, `idle`.
        """
        s = self.state
        if s is None:
            raise RuntimeError("call set_state() first")
        a_alt, a_yaw, a_fwd, a_side = (int(v) for v in action)
        for v in (a_alt, a_yaw, a_fwd, a_side):
            if v not in (0, 1, 2):
                raise ValueError(f"action branches must be 0, 1 or 2: {tuple(action)}")

        info = {"new_segments": 0, "hit": False, "out": False, "heading_angle": None, "marked": []}

        if (a_alt, a_yaw, a_fwd, a_side) == (1, 1, 1, 1):
            s.idle += 1
            pair = self.nearest_pair(s.x, s.z)
            info.update(pair=pair, adjacent=abs(pair[0] - pair[1]) == 1, idle=s.idle)
            if s.idle > IDLE_LIMIT:
                return FAIL_REWARD, True, EVENT_IDLE, info
            return 0.0, False, EVENT_NONE, info

        # forward / right from the new yaw
        alt = s.alt + {0: ALT_STEP, 1: 0.0, 2: -ALT_STEP}[a_alt]
        yaw = s.yaw + {0: -YAW_STEP, 1: 0.0, 2: YAW_STEP}[a_yaw]
        yaw = self._wrap_yaw(yaw)
        r = math.radians(yaw)
        fwd = (math.sin(r), math.cos(r))
        right = (math.cos(r), -math.sin(r))
        df = {0: FORWARD_STEP, 1: 0.0, 2: -FORWARD_STEP}[a_fwd]
        ds = {0: -SIDE_STEP, 1: 0.0, 2: SIDE_STEP}[a_side]
        x = s.x + df * fwd[0] + ds * right[0]
        z = s.z + df * fwd[1] + ds * right[1]
        s.x, s.z, s.alt, s.yaw = _f32(x), _f32(z), _f32(alt), yaw

        hit = self.hits_bridge(s.x, s.z, s.alt, s.yaw)
        out = not self.in_volume(s.x, s.z, s.alt)

        pair = self.nearest_pair(s.x, s.z)
        adjacent = abs(pair[0] - pair[1]) == 1
        new = 0
        heading_fail = False
        if adjacent and not hit and not out:
            marked = self.progress_segments(pair, s.progressed, s.last_pair)
            new = int(sum(not s.visited[k] for k in marked))
            s.visited[marked] = True
            s.progressed = True
            s.last_pair = pair
            info["marked"] = marked
            angle = self.heading_angle(s.yaw, pair)
            info["heading_angle"] = angle
            heading_fail = angle > HEADING_LIMIT

        if new > 0:
            s.idle = 0
        else:
            s.idle += 1
        no_progress = s.idle > IDLE_LIMIT
        lap = bool(s.visited.all())

        info.update(new_segments=new, pair=pair, adjacent=adjacent, hit=hit, out=out, idle=s.idle)
        for flag, event in (
            (hit, EVENT_BRIDGE),
            (out, EVENT_OUT_OF_VOLUME),
            (heading_fail, EVENT_HEADING),
            (no_progress, EVENT_NO_PROGRESS),
        ):
            if flag:
                return FAIL_REWARD, True, event, info
        reward = LAP_REWARD * new / self.n
        if lap:
            return reward, True, EVENT_LAP, info
        return reward, False, EVENT_NONE, info
