"""Under ``mpiexec -n P``: the MPI exchange's neighbour lists against a brute-force search.

Random particles in a box (periodic on the axes given), split over P ranks; after the
rebuild, every rank's list pairs (owned particle, owned or ghost) closer than the cut-off
are gathered and compared with an O(N^2) minimum-image search over all particles; then the
particles move (less than half the skin), the ghosts are refreshed with ``update`` and the
comparison is repeated with the new distances; then a rebuild migrates them and the owned
ids must still partition the set. Prints ``OK <details>`` on rank 0, or raises.
"""

import sys

import numpy as np
from mpi4py import MPI

from ppme_runtime import Domain, ParticleSet, PropSpec, Scene, brute_force_pairs
from ppme_runtime.mpi import Decomposition, MPIExchange


def pairs_within(scene, name, cutoff):
    ps = scene.sets[name]
    idi, idj = scene.lists["nb"].pairs(scene.sets, name, name)
    b = scene.lists["nb"].blocks[(name, name)]
    rows = np.repeat(np.arange(b.start.size - 1), np.diff(b.start))
    d = ps.arrays["pos"][rows] - ps.arrays["pos"][b.index]
    close = np.einsum("ij,ij->i", d, d) < cutoff ** 2
    return set(zip(idi[close].tolist(), idj[close].tolist()))


def main():
    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()
    boundaries = tuple(sys.argv[1].split(",")) if len(sys.argv) > 1 else ("periodic",) * 3
    rng = np.random.default_rng(7)  # the same particles on every rank
    dom = Domain([0, 0, 0], [6.0, 5.0, 4.0], boundaries)
    n = 1500
    pos = rng.uniform(dom.lo, dom.hi, size=(n, 3))
    cutoff, skin = 0.9, 0.3
    ps = ParticleSet("p", 3, {"q": PropSpec()}, pos, ghosted=("q",))
    ps.arrays["q"][:n] = ps.arrays["id"][:n] * 0.5
    scene = Scene(dom)
    scene.add_set(ps)
    scene.neighbour_list("nb", ["p"], cutoff, skin)
    decomp = Decomposition.from_points(dom, comm.Get_size(), pos)
    keep = decomp.owner(pos) == rank
    ps.remove(~keep, count_as_removed=False)
    ex = MPIExchange(dom, comm, decomp)
    scene.exchange = ex
    scene.comm = comm
    scene.setup()

    def check(gathered, label):
        ids, all_pos = gathered
        mine = pairs_within(scene, "p", cutoff)
        got = set().union(*comm.allgather(mine))
        want = {(int(ids[i]), int(ids[j]))
                for i, j in brute_force_pairs(all_pos, all_pos, cutoff, dom, same=True)}
        if got != want:
            raise AssertionError(f"rank {rank} {label}: {len(got ^ want)} pairs differ "
                                 f"({len(got)} found, {len(want)} expected)")
        # ghosts carry the ghosted property of their owner
        g = slice(ps.n_local, ps.n_total)
        if not np.array_equal(ps.arrays["q"][g], ps.arrays["id"][g] * 0.5):
            raise AssertionError(f"rank {rank} {label}: ghost property q is not its owner's")
        return len(got)

    def gather_pos():
        ids = np.concatenate(comm.allgather(ps.arrays["id"][:ps.n_local]))
        p = np.concatenate(comm.allgather(ps.arrays["pos"][:ps.n_local]))
        expected = n - comm.allreduce(ps.removed)  # removed beyond an open side
        if np.unique(ids).size != expected or ids.size != expected:
            raise AssertionError(f"ids are not a partition: {ids.size} owned, "
                                 f"{np.unique(ids).size} distinct, {expected} expected")
        return ids, p

    npairs = check(gather_pos(), "after build")
    # move every particle by less than skin / 2, refresh ghosts, compare again
    step = np.random.default_rng(11 + rank).uniform(-1, 1, (ps.n_local, 3)) * (0.45 * skin / np.sqrt(3))
    ps.arrays["pos"][:ps.n_local] += step
    if not dom.open.any():
        assert not scene.needs_rebuild()
    scene.update_ghosts("p", ("pos", "q"))
    check(gather_pos(), "after update")
    # the refresh's persistent receives are bound to the arrays' memory: after the arrays
    # are reallocated (a set that grows) a refresh must write into the new arrays
    assert ps.reserve(ps.capacity + 64)
    ps.arrays["pos"][:ps.n_local] -= 0.5 * step
    ps.arrays["q"][ps.n_local:ps.n_total] = -1.0  # stale ghost values the refresh must replace
    scene.update_ghosts("p", ("pos", "q"))
    check(gather_pos(), "after update into reallocated arrays")
    # a large move: the rebuild migrates particles, and the lists are right again
    ps.arrays["pos"][:ps.n_local] += np.array([1.3, -0.7, 0.4])
    assert scene.needs_rebuild()
    scene.rebuild()
    check(gather_pos(), "after migration")
    removed = comm.allreduce(ps.removed)
    migrated = comm.allreduce(ex.migrated)
    if rank == 0:
        print(f"OK ranks={comm.Get_size()} dims={decomp.dims} pairs={npairs} "
              f"migrated={migrated} removed={removed}")


if __name__ == "__main__":
    main()
