"""Time integrators as helpers that generated code drives.

Generated code evaluates right-hand sides with its own kernels (they know the equations);
these helpers own the update rules and stage buffers. All act on the owned slots
[0, n) of arrays whose first axis is the slot (scalars (cap,), vectors (cap, dim)).

- ``euler(y, rhs, dt, n)``:  y += dt · rhs.
- ``RK4(set, names)``: classic 4-stage Runge-Kutta with stage buffers::

      rk.begin()
      for s in range(4):
          <kernel writes dy/dt into rk.k[name] from the current y = ps[name] (fetch it now)>
          rk.stage(s, dt)              # y = y0 + c_{s+1} dt k  (s < 3), final combination at s = 3

  Stage 0 makes the state array y0 by swapping buffers (no copy), so the property arrays
  change identity within a step; same arithmetic as the textbook form, bit for bit.

  ``rk.stage_time(s, t, dt)`` is the time at which stage s evaluates.
- ``Leapfrog``: the equations in written order, each y += dt · rhs with the values already
  updated (kick then drift: v += dt F/m; pos += dt v; ω += dt T/I) -- i.e. ``euler`` per
  equation; ``leapfrog_update`` is the same rule, named for readability.
- ``VelocityVerlet``: v += dt/2 · a; x += dt · v; <forces>; v += dt/2 · a. ``half_kick`` and
  ``drift`` are the pieces; ``primed`` tells whether forces for the current positions exist
  (the first step computes them before the first half kick).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .particles import ParticleSet


@njit(cache=True)
def _axpy(y, x, a, m):
    for i in range(m):
        y[i] += a * x[i]


@njit(cache=True)
def _rk_first(y, y0, k, acc, a, m):
    """Stage 1: acc = k1 and y = y0 + a k1 (y0 is the state, taken without a copy)."""
    for i in range(m):
        ki = k[i]
        acc[i] = ki
        y[i] = y0[i] + a * ki


@njit(cache=True)
def _rk_mid(y, y0, k, acc, a, m):
    """Stages 2 and 3: acc += 2 k and y = y0 + a k."""
    for i in range(m):
        ki = k[i]
        acc[i] = acc[i] + 2.0 * ki
        y[i] = y0[i] + a * ki


@njit(cache=True)
def _rk_last(y, y0, k, acc, a, m):
    """Stage 4: y = y0 + a (acc + k4) with a = dt/6."""
    for i in range(m):
        y[i] = y0[i] + a * (acc[i] + k[i])


def _flat(a: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    per = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
    return a.reshape(-1), n * per


def euler(y: np.ndarray, rhs: np.ndarray, dt: float, n: int) -> None:
    """y[:n] += dt · rhs[:n] (in place)."""
    yf, m = _flat(y, n)
    xf, _ = _flat(rhs, n)
    _axpy(yf, xf, float(dt), m)


leapfrog_update = euler


class RK4:
    C = (0.5, 0.5, 1.0)
    W = (1.0, 2.0, 2.0, 1.0)

    def __init__(self, ps: ParticleSet, names):
        self.ps = ps
        self.names = list(names)
        self.y0: dict[str, np.ndarray] = {}
        self.acc: dict[str, np.ndarray] = {}
        self.k: dict[str, np.ndarray] = {}
        self._alloc()

    def _alloc(self):
        ps = self.ps
        for name in self.names:
            shape = (ps.capacity,) + ps.arrays[name].shape[1:]
            for buf in (self.y0, self.acc, self.k):
                if name not in buf or buf[name].shape != shape:
                    buf[name] = np.zeros(shape, ps.arrays[name].dtype)
            # ghost and free slots of the swapped-in buffer must hold the set's values
            y0 = self.y0[name]
            y0[ps.n_local:] = ps.arrays[name][ps.n_local:]

    def begin(self) -> None:
        self._alloc()  # capacity may have grown since the last step

    def stage_time(self, s: int, t: float, dt: float) -> float:
        return t + (0.0, 0.5, 0.5, 1.0)[s] * dt

    def stage(self, s: int, dt: float) -> None:
        """Combine stage s. At s = 0 the state array becomes y0 by a buffer swap (no copy),
        so ``ps[name]`` is a different array after this call: fetch arrays per stage."""
        ps = self.ps
        n = ps.n_local
        for name in self.names:
            if s == 0:
                state = ps.arrays[name]
                ps.arrays[name] = self.y0[name]
                self.y0[name] = state
            y, _ = _flat(ps.arrays[name], n)
            y0, _ = _flat(self.y0[name], n)
            k, m = _flat(self.k[name], n)
            acc, _ = _flat(self.acc[name], n)
            if s == 0:
                _rk_first(y, y0, k, acc, self.C[0] * dt, m)
            elif s < 3:
                _rk_mid(y, y0, k, acc, self.C[s] * dt, m)
            else:
                _rk_last(y, y0, k, acc, dt / 6.0, m)


class VelocityVerlet:
    def __init__(self):
        self.primed = False  # forces for the current positions exist

    @staticmethod
    def half_kick(v: np.ndarray, accel: np.ndarray, dt: float, n: int, scale: float = 1.0) -> None:
        """v += dt/2 · scale · accel (scale = 1/m when accel is a force)."""
        euler(v, accel, 0.5 * dt * scale, n)

    @staticmethod
    def drift(pos: np.ndarray, v: np.ndarray, dt: float, n: int) -> None:
        euler(pos, v, dt, n)
