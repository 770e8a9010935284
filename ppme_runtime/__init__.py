"""ppme_runtime: the library that generated ppme modules import (see docs/runtime.md).

Storage (``ParticleSet``), domain and boundaries (``Domain``), layouts (``grid``,
``lattice``, ``box``), ghosts (``PeriodicSelfExchange``), cell/Verlet lists
(``NeighbourList``), per-contact state (``ContactState``), the rebuild cycle (``Scene``),
operators (``DCPSE``, ``GridStencil``), integrators, reductions, output and the
non-finite check.
"""

from .checks import NonFiniteError, check_finite, find_nonfinite
from .contacts import ContactState
from .domain import OPEN, PERIODIC, WALL, Domain
from .ghosts import PeriodicSelfExchange
from .integrators import RK4, VelocityVerlet, euler, leapfrog_update
from .layouts import box, grid, lattice
from .neighbours import Block, CellGrid, NeighbourList, brute_force_pairs
from .operators import DCPSE, GridStencil, lap2_periodic
from .output import (CSVSeries, FrameWriter, PVDSeries, atomic_open, atomic_write_bytes,
                     atomic_write_text, read_csv, write_png, write_vtu)
from .particles import INTEGER, SCALAR, VECTOR, ParticleSet, PropSpec
from .reductions import count, reduce_max, reduce_mean, reduce_min, reduce_sum, removed
from .scene import Scene

__all__ = [
    "NonFiniteError", "check_finite", "find_nonfinite", "ContactState", "OPEN", "PERIODIC",
    "WALL", "Domain", "PeriodicSelfExchange", "RK4", "VelocityVerlet", "euler",
    "leapfrog_update", "box", "grid", "lattice", "Block", "CellGrid", "NeighbourList",
    "brute_force_pairs", "DCPSE", "GridStencil", "lap2_periodic", "CSVSeries", "FrameWriter",
    "PVDSeries", "atomic_open", "atomic_write_bytes", "atomic_write_text", "read_csv",
    "write_png", "write_vtu", "INTEGER", "SCALAR", "VECTOR", "ParticleSet", "PropSpec",
    "count", "reduce_max", "reduce_mean", "reduce_min", "reduce_sum", "removed", "Scene",
]
