"""Under ``mpiexec -n P``: ``MPIGridStencil`` on each rank's block against ``GridStencil``
on the whole grid (∇², ∂/∂x_a, ∇), for the boundaries given (``periodic,wall`` ...) and a
grid shape (``40x30``). The same formulas in the same order: the values must be equal bit
for bit, one-sided stencils at physical sides included. Prints ``OK ...`` on rank 0.
"""

import sys

import numpy as np
from mpi4py import MPI

from ppme_runtime import Domain, GridStencil, grid
from ppme_runtime.mpi import Decomposition, MPIGridStencil


def main():
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    boundaries = tuple(sys.argv[1].split(","))
    shape = tuple(int(x) for x in sys.argv[2].split("x"))
    dim = len(shape)
    dom = Domain([0.0] * dim, [1.0 + 0.5 * a for a in range(dim)], boundaries)
    pts, h = grid(dom.lo, dom.hi, shape)
    # a smooth field plus noise: every difference formula sees distinct values
    u = np.sin(2 * np.pi * pts[:, 0] / dom.length[0]) + 0.3 * pts.sum(axis=1) ** 2
    u += np.random.default_rng(5).normal(0, 0.01, u.size)
    full = GridStencil(shape, h, dom.periodic)
    want_lap = full.laplacian(u, np.empty(u.size))
    want_grad = full.gradient(u, np.empty((u.size, dim)))

    dec = Decomposition.for_grid(dom, comm.Get_size(), shape, h)
    keep = np.flatnonzero(dec.owner(pts) == rank)
    idx = np.array(np.unravel_index(keep, shape))
    offset = idx.min(axis=1)
    lshape = idx.max(axis=1) - offset + 1
    assert int(np.prod(lshape)) == keep.size, "a rank's points are not a block"
    st = MPIGridStencil(comm, dec, shape, offset, lshape, h, dom.periodic)
    local_u = u[keep]
    got_lap = st.laplacian(local_u, np.empty(keep.size))
    got_grad = st.gradient(local_u, np.empty((keep.size, dim)))
    got_dx = st.diff(local_u, 0, np.empty(keep.size))
    ok = (np.array_equal(got_lap, want_lap[keep]) and np.array_equal(got_grad, want_grad[keep])
          and np.array_equal(got_dx, want_grad[keep, 0]))
    if not ok:
        err = np.max(np.abs(got_lap - want_lap[keep]))
        raise AssertionError(f"rank {rank}: stencil differs from one rank (lap err {err:g})")
    sent = comm.allreduce(st.halo_bytes)
    if rank == 0:
        print(f"OK ranks={comm.Get_size()} dims={dec.dims} shape={shape} halo_bytes={sent}")


if __name__ == "__main__":
    main()
