"""The non-finite check: the first NaN/Inf among the owned particles' properties, named by
step, set, particle id and property, so a diverging run stops with a message a user can act
on instead of silently writing NaN frames."""

from __future__ import annotations

import numpy as np
from numba import njit

from .particles import ParticleSet


class NonFiniteError(FloatingPointError):
    def __init__(self, step: int, set_name: str, particle_id: int, prop: str, component: int,
                 value: float, time: float | None = None):
        self.step = step
        self.set_name = set_name
        self.particle_id = particle_id
        self.prop = prop
        self.component = component
        self.value = value
        comp = f"[{'xyz'[component] if component < 3 else component}]" if component >= 0 else ""
        when = f"step {step}" + (f" (t = {time:g})" if time is not None else "")
        super().__init__(
            f"non-finite value at {when}: particle id {particle_id} of set {set_name!r}, "
            f"property {prop}{comp} = {value}")


@njit(cache=True)
def _first_nonfinite(a, n):
    """(slot, component) of the first non-finite value in a[:n], or (-1, -1)."""
    if a.ndim == 1:
        for i in range(n):
            if not np.isfinite(a[i]):
                return i, -1
    else:
        m = a.shape[1]
        flat = a.reshape(-1)
        for k in range(n * m):
            if not np.isfinite(flat[k]):
                return k // m, k % m
    return -1, -1


def find_nonfinite(ps: ParticleSet, names=None):
    """(property, slot, component) of the first non-finite value, or None. ``pos`` first."""
    names = ["pos", *ps.props] if names is None else list(names)
    for name in names:
        a = ps.arrays[name]
        if not np.issubdtype(a.dtype, np.floating):
            continue
        if a.ndim == 1:
            slot, comp = _first_nonfinite(a, ps.n_local)
        else:
            slot, comp = _first_nonfinite(np.ascontiguousarray(a), ps.n_local)
        if slot >= 0:
            return name, int(slot), int(comp)
    return None


def check_finite(sets, step: int, time: float | None = None, names: dict | None = None) -> None:
    """Raise ``NonFiniteError`` for the first non-finite value in any of ``sets``."""
    if isinstance(sets, ParticleSet):
        sets = [sets]
    for ps in sets:
        hit = find_nonfinite(ps, None if names is None else names.get(ps.name))
        if hit is not None:
            name, slot, comp = hit
            a = ps.arrays[name]
            value = float(a[slot] if comp < 0 else a[slot, comp])
            raise NonFiniteError(step, ps.name, int(ps.arrays["id"][slot]), name, comp, value, time)
