"""An independent NumPy CliffCircular, one env at a time (gym style), for equivalence tests
and the NumPy side of the throughput benchmark.

Shares no code or tables with `synjax.envs.cliff_circular`: the track and projection table are
typed in from ../shared/spec/cliff_circular.md. Observations int8 (25,), 1 = cliff.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

SIZE = 12
MAX_STEPS = 128
CLIFF_REWARD = -100.0

# The central track, clockwise from the top-left (spec, "Central track").
TRACK = (
    [(3, 3), (3, 4), (3, 5), (3, 6), (3, 7), (3, 8)]
    + [(4, 8), (5, 8), (6, 8), (7, 8), (8, 8)]
    + [(8, 7), (8, 6), (8, 5), (8, 4), (8, 3)]
    + [(7, 3), (6, 3), (5, 3), (4, 3)]
)

# The spec's projection table, rows 2-9, cols 2-9; None = central cliff.
_C = None
PROJECTION_TABLE = [
    [(0,), (0,), (1,), (2,), (3,), (4,), (5,), (5,)],
    [(0,), (0,), (1,), (2,), (3,), (4,), (5,), (5,)],
    [(19,), (19,), (19, 0, 1), (2,), (3,), (4, 5, 6), (6,), (6,)],
    [(18,), (18,), (18,), _C, _C, (7,), (7,), (7,)],
    [(17,), (17,), (17,), _C, _C, (8,), (8,), (8,)],
    [(16,), (16,), (14, 15, 16), (13,), (12,), (9, 10, 11), (9,), (9,)],
    [(15,), (15,), (14,), (13,), (12,), (11,), (10,), (10,)],
    [(15,), (15,), (14,), (13,), (12,), (11,), (10,), (10,)],
]
PROJECTION = {
    (r + 2, c + 2): cells
    for r, row in enumerate(PROJECTION_TABLE)
    for c, cells in enumerate(row)
    if cells is not None
}
WALKABLE = sorted(PROJECTION)  # the 60 walkable cells, row-major

MOVES = {0: (0, 0), 1: (-1, 0), 2: (0, 1), 3: (1, 0), 4: (0, -1)}


def base_cliffs() -> np.ndarray:
    """bool (12, 12): the border two cells thick and the central 2 x 2 block."""
    cliff = np.ones((SIZE, SIZE), dtype=bool)
    for r, c in WALKABLE:
        cliff[r, c] = False
    return cliff


class CliffCircularNP:
    """One CliffCircular episode at a time (gym style)."""

    def __init__(self, n_extra_cliffs: int = 2, max_steps: int = MAX_STEPS, obs_side: int = 5):
        self.n_extra_cliffs = n_extra_cliffs
        self.max_steps = max_steps
        self.obs_side = obs_side
        self._base = base_cliffs()
        self.cliffs = self._base.copy()
        self.pos = WALKABLE[0]
        self.visited: set[int] = set()
        self.time = 0
        self.done = True

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw the extra cliffs, then the start among the remaining walkable cells."""
        idx = rng.choice(len(WALKABLE), size=self.n_extra_cliffs, replace=False)
        extra = [WALKABLE[i] for i in idx]
        free = [cell for cell in WALKABLE if cell not in extra]
        start = free[int(rng.integers(len(free)))]
        return self.reset_to(extra, start)

    def reset_to(
        self, extra_cliffs: Iterable[tuple[int, int]], start: tuple[int, int]
    ) -> np.ndarray:
        """Start an episode with the given extra cliff cells and start cell."""
        self.cliffs = self._base.copy()
        for r, c in extra_cliffs:
            self.cliffs[int(r), int(c)] = True
        start = (int(start[0]), int(start[1]))
        if self.cliffs[start]:
            raise ValueError(f"start {start} is a cliff")
        self.pos = start
        self.visited = set()
        self.time = 0
        self.done = False
        return self.observation()

    def observation(self) -> np.ndarray:
        h = self.obs_side // 2
        r, c = self.pos
        padded = np.pad(self.cliffs, h, constant_values=True)
        return padded[r : r + 2 * h + 1, c : c + 2 * h + 1].reshape(-1).astype(np.int8)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.done:
            raise RuntimeError("step() after the episode ended: call reset()")
        dr, dc = MOVES[int(action)]
        self.pos = (self.pos[0] + dr, self.pos[1] + dc)
        self.time += 1
        if self.cliffs[self.pos]:
            reward, terminated = CLIFF_REWARD, True
        else:
            new = set(PROJECTION[self.pos]) - self.visited
            self.visited |= new
            reward = float(len(new))
            terminated = len(self.visited) == len(TRACK)
        truncated = self.time >= self.max_steps
        self.done = terminated or truncated
        return self.observation(), reward, terminated, truncated, {"time": self.time}
