"""The column search (dense 3-d sets): a list built through its overflow path (the index
buffer too small, entries counted, the buffer grown, the search run again) equals the list
built with room to spare, entry for entry and in the same order, and holds every pair
within range once, each row's surely-inside entries first."""

import numpy as np
import pytest

from ppme_runtime import CellGrid, Domain, ParticleSet, PropSpec, Scene, brute_force_pairs


def dense_scene(boundaries, half, seed):
    rng = np.random.default_rng(seed)
    hi = np.array([5.0, 6.0, 4.5])
    scene = Scene(Domain(np.zeros(3), hi, boundaries))
    scene.add_set(ParticleSet("a", 3, {"v": PropSpec("vector")}, rng.uniform(0, 1, (1500, 3)) * hi))
    nl = scene.neighbour_list("nb", ["a"], cutoff=1.2, skin=0.3, half=half)
    scene.setup()
    d, m = scene.domain, scene.margin
    grid = CellGrid(d.lo - m, d.hi + m, m, 2 * 1500)
    assert grid.fine > 1  # the column search
    return scene, nl, grid


@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("boundaries", ["periodic", ("periodic", "open", "wall")])
def test_overflow_path_gives_the_same_list(boundaries, half):
    scene, nl, grid = dense_scene(boundaries, half, seed=11)
    roomy = nl.block("a", "a")
    start, index, inner = roomy.start.copy(), roomy.index.copy(), roomy.inner.copy()
    for cap in (1, int(0.6 * index.size), index.size - 1):
        nl._capacity[("a", "a")] = cap  # the next build starts with this buffer size
        nl.build(scene.sets, grid)
        b = nl.block("a", "a")
        assert np.array_equal(b.start, start)
        assert np.array_equal(b.index, index)
        assert np.array_equal(b.inner, inner)
    # and the list is right: every pair within range exactly once (half: one orientation
    # for owned pairs), each row's entries within cutoff - skin before the others
    a = scene["a"]
    pos_all = a["pos"][: a.n_total]
    n = a.n_local
    rows = np.repeat(np.arange(n), np.diff(start))
    got = {(int(i), int(j)) for i, j in zip(rows, index)}
    assert len(got) == index.size
    ids = a["id"][: a.n_total]
    want = brute_force_pairs(a.local("pos"), a.local("pos"), nl.range, scene.domain, same=True)
    got_ids = {(int(ids[i]), int(ids[j])) for i, j in got}
    if half:  # an owned pair in one orientation only, then both count
        direct = {(i, j) for i, j in got if j < n}
        assert all((j, i) not in direct for i, j in direct)
        got_ids |= {(j, i) for i, j in got_ids}
    assert got_ids == {(int(ids[i]), int(ids[j])) for i, j in want}
    r = np.linalg.norm(pos_all[rows] - pos_all[index], axis=1)
    first = np.repeat(inner - start[:-1], np.diff(start))
    rank_in_row = np.arange(index.size) - np.repeat(start[:-1], np.diff(start))
    surely = rank_in_row < first
    assert np.all(r[surely] < nl.cutoff - nl.skin)
    assert np.all(r[~surely] >= (nl.cutoff - nl.skin) * (1 - 1e-9))
    assert np.all(r < nl.range)
