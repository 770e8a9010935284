"""The simulation box and its boundaries.

Per axis: ``periodic`` (particles are wrapped at each rebuild and seen through ghost images),
``wall`` (specular reflection of position and velocity, applied every step after a drift) or
``open`` (a particle beyond the side is removed at the next rebuild and counted in
``ParticleSet.removed``). Positions are wrapped only when the lists are rebuilt, as in LAMMPS,
so between rebuilds ghosts are exact shifted copies of their owners.
"""

from __future__ import annotations

import numpy as np
from numba import njit

PERIODIC, WALL, OPEN = "periodic", "wall", "open"
BOUNDARIES = (PERIODIC, WALL, OPEN)


class Domain:
    def __init__(self, lo, hi, boundaries="periodic"):
        self.lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        self.hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        if self.lo.shape != self.hi.shape or np.any(self.hi <= self.lo):
            raise ValueError(f"domain needs lo < hi on every axis, got {self.lo} .. {self.hi}")
        self.dim = self.lo.size
        if isinstance(boundaries, str):
            boundaries = (boundaries,) * self.dim
        self.boundaries = tuple(boundaries)
        if len(self.boundaries) != self.dim or any(b not in BOUNDARIES for b in self.boundaries):
            raise ValueError(f"one boundary of {BOUNDARIES} per axis, got {boundaries!r}")
        self.length = self.hi - self.lo
        self.periodic = np.array([b == PERIODIC for b in self.boundaries])
        self.wall = np.array([b == WALL for b in self.boundaries])
        self.open = np.array([b == OPEN for b in self.boundaries])

    def wrap(self, pos: np.ndarray) -> None:
        """Map owned positions into [lo, hi) on the periodic axes (in place)."""
        for a in np.flatnonzero(self.periodic):
            x = pos[:, a]
            x -= self.length[a] * np.floor((x - self.lo[a]) / self.length[a])
            # floor rounding can leave x == hi; hi belongs to the next image
            x[x >= self.hi[a]] -= self.length[a]

    def outside_open(self, pos: np.ndarray) -> np.ndarray:
        """Mask of positions beyond an open side."""
        mask = np.zeros(pos.shape[0], dtype=bool)
        for a in np.flatnonzero(self.open):
            mask |= (pos[:, a] < self.lo[a]) | (pos[:, a] > self.hi[a])
        return mask

    def reflect(self, pos: np.ndarray, vel: np.ndarray | None, n: int) -> int:
        """Specular reflection at wall sides for the first n particles. Returns how many hit."""
        if not self.wall.any():
            return 0
        v = vel if vel is not None else np.zeros((0, self.dim))
        return _reflect(pos, v, n, self.lo, self.hi, self.wall, vel is not None)

    def minimum_image(self, d: np.ndarray) -> np.ndarray:
        """Minimum-image separation vectors on the periodic axes (for references and tests)."""
        d = np.array(d, dtype=np.float64, copy=True)
        for a in np.flatnonzero(self.periodic):
            d[..., a] -= self.length[a] * np.round(d[..., a] / self.length[a])
        return d

    def __repr__(self) -> str:
        return f"Domain({self.lo.tolist()}, {self.hi.tolist()}, {self.boundaries})"


@njit(cache=True)
def _reflect(pos, vel, n, lo, hi, wall, has_vel):
    hits = 0
    for i in range(n):
        for a in range(pos.shape[1]):
            if not wall[a]:
                continue
            x = pos[i, a]
            if x < lo[a]:
                pos[i, a] = 2.0 * lo[a] - x
            elif x > hi[a]:
                pos[i, a] = 2.0 * hi[a] - x
            else:
                continue
            hits += 1
            if has_vel:
                vel[i, a] = -vel[i, a]
    return hits
