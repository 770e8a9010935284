"""Reductions over the owned particles (ghosts never count).

Each helper reduces locally and then across ranks when the scene has a communicator, so
observables and stability checks are global. ``values`` is an array over slots (scalar or
vector per particle) or a per-particle expression already evaluated into an array.
"""

from __future__ import annotations

import numpy as np

from .particles import ParticleSet


def _allreduce(comm, x, op_name: str):
    if comm is None:
        return x
    from mpi4py import MPI

    op = {"sum": MPI.SUM, "min": MPI.MIN, "max": MPI.MAX}[op_name]
    arr = np.atleast_1d(np.asarray(x, dtype=np.float64))
    out = np.empty_like(arr)
    comm.Allreduce(arr, out, op=op)
    return out if np.ndim(x) else float(out[0])


def count(ps: ParticleSet, comm=None) -> int:
    return int(_allreduce(comm, float(ps.n_local), "sum"))


def removed(ps: ParticleSet, comm=None) -> int:
    """Particles removed at open boundaries so far (the ``removed(SET)`` observable)."""
    return int(_allreduce(comm, float(ps.removed), "sum"))


def reduce_sum(values: np.ndarray, n: int, comm=None):
    s = np.sum(values[:n], axis=0, dtype=np.float64)
    return _allreduce(comm, s if np.ndim(s) else float(s), "sum")


def reduce_mean(values: np.ndarray, n: int, comm=None):
    total = reduce_sum(values, n, comm)
    cnt = _allreduce(comm, float(n), "sum")
    return total / cnt if cnt else total * np.nan


def reduce_min(values: np.ndarray, n: int, comm=None):
    m = np.min(values[:n], axis=0) if n else np.full(values.shape[1:], np.inf)
    return _allreduce(comm, m if np.ndim(m) else float(m), "min")


def reduce_max(values: np.ndarray, n: int, comm=None):
    m = np.max(values[:n], axis=0) if n else np.full(values.shape[1:], -np.inf)
    return _allreduce(comm, m if np.ndim(m) else float(m), "max")
