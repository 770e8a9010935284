"""Cell and Verlet lists against an O(N²) minimum-image pair search."""

import numpy as np
import pytest

from ppme_runtime import CellGrid, Domain, ParticleSet, PropSpec, Scene, brute_force_pairs


def expected_entries(scene, s, t, r, half):
    """The entries a list must hold, from brute force (ids). For a half list an owned pair
    is given as a frozenset: either orientation, exactly once."""
    ps, pt = scene[s], scene[t]
    P, Q = ps.local("pos"), pt.local("pos")
    ids, idt = ps.local("id"), pt.local("id")
    pairs = brute_force_pairs(P, Q, r, scene.domain, same=(s == t))
    out = set()
    for i, j in pairs:
        a, b = int(ids[i]), int(idt[j])
        if half and s == t:
            direct = np.linalg.norm(P[i] - Q[j]) < r
            if direct:  # owned-owned: once, in either particle's list
                out.add(frozenset((a, b)))
            else:  # through a periodic image: each side keeps its own
                out.add((a, b))
        else:
            out.add((a, b))
    return out


def listed_entries(scene, nl, s, t, expected=None):
    """The entries of a block; owned pairs of a half list as frozensets (compared with
    ``expected``: a pair listed in both orientations would be counted twice, and fail)."""
    idi, idj = nl.pairs(scene.sets, s, t)
    got = list(zip(idi.tolist(), idj.tolist()))
    assert len(got) == len(set(got)), "an entry is listed twice"
    if expected is None or not any(isinstance(e, frozenset) for e in expected):
        return set(got)
    out = []
    for a, b in got:
        out.append(frozenset((a, b)) if frozenset((a, b)) in expected else (a, b))
    assert len(out) == len(set(out)), "an owned pair of a half list is listed twice"
    return set(out)


def make_scene(boundaries, half, dim=3, n_a=400, n_b=150, seed=3, cutoff=0.8, skin=0.25):
    rng = np.random.default_rng(seed)
    hi = np.array([5.0, 6.0, 4.5])[:dim]
    scene = Scene(Domain(np.zeros(dim), hi, boundaries))
    scene.add_set(ParticleSet("a", dim, {"v": PropSpec("vector")}, rng.uniform(0, 1, (n_a, dim)) * hi))
    scene.add_set(ParticleSet("b", dim, {}, rng.uniform(0, 1, (n_b, dim)) * hi, immobile=True,
                              first_id=10_000))
    nl = scene.neighbour_list("nb", ["a", "b"], cutoff=cutoff, skin=skin, half=half)
    scene.setup()
    return scene, nl


@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("boundaries", ["periodic", ("periodic", "open", "periodic"),
                                        ("wall", "open", "open")])
def test_lists_match_brute_force_3d(boundaries, half):
    scene, nl = make_scene(boundaries, half)
    assert set(nl.blocks) == {("a", "a"), ("a", "b")}  # immobile b is a target only
    for s, t in nl.blocks:
        expected = expected_entries(scene, s, t, nl.range, half)
        assert listed_entries(scene, nl, s, t, expected) == expected


@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("boundaries", ["periodic", ("periodic", "open", "wall")])
def test_dense_lists_on_columns_match_brute_force(boundaries, half):
    # ~11 particles per range³: the grid is made of columns (the search by z-windows)
    scene, nl = make_scene(boundaries, half, n_a=1500, cutoff=1.2, skin=0.3)
    d, m = scene.domain, scene.margin
    assert CellGrid(d.lo - m, d.hi + m, m, 2 * 1650).fine > 1
    for s, t in nl.blocks:
        expected = expected_entries(scene, s, t, nl.range, half)
        assert listed_entries(scene, nl, s, t, expected) == expected


def test_lists_match_brute_force_2d_periodic():
    scene, nl = make_scene("periodic", half=True, dim=2, n_a=300, n_b=80)
    for s, t in nl.blocks:
        expected = expected_entries(scene, s, t, nl.range, True)
        assert listed_entries(scene, nl, s, t, expected) == expected


def test_no_pair_is_missed_until_half_skin_displacement():
    """Move every particle by just under skin/2 without a rebuild: every pair now within the
    cut-off must already be listed (the Verlet criterion is sufficient)."""
    scene, nl = make_scene("periodic", half=False)
    a = scene["a"]
    rng = np.random.default_rng(7)
    d = rng.normal(size=(a.n_local, 3))
    d *= (0.499 * nl.skin) / np.linalg.norm(d, axis=1)[:, None]
    a.local("pos")[:] += d
    assert not scene.needs_rebuild()
    scene.update_ghosts("a", ("pos",))
    listed = listed_entries(scene, nl, "a", "a")
    now = expected_entries(scene, "a", "a", nl.cutoff, half=False)
    assert now <= listed
    # one particle further than skin/2 triggers a rebuild
    a.local("pos")[0] += np.array([0.51 * nl.skin, 0, 0]) - d[0]
    assert scene.needs_rebuild()


def test_sort_by_cell_keeps_ids_and_values():
    rng = np.random.default_rng(1)
    scene = Scene(Domain([0, 0, 0], [4, 4, 4], "periodic"))
    pos = rng.uniform(0, 4, (500, 3))
    a = scene.add_set(ParticleSet("a", 3, {"v": PropSpec("vector")}, pos))
    a.local("v")[:] = pos * 10  # a value tied to each particle
    before = {int(i): p.copy() for i, p in zip(a.local("id"), pos)}
    scene.neighbour_list("nb", ["a"], 0.5, 0.1)
    scene.setup()
    assert not np.array_equal(a.local("id"), np.arange(500))  # it did reorder
    for i, p, v in zip(a.local("id"), a.local("pos"), a.local("v")):
        np.testing.assert_array_equal(p, before[int(i)])
        np.testing.assert_array_equal(v, before[int(i)] * 10)
    # cell order: consecutive slots are mostly close in space
    steps = np.linalg.norm(np.diff(a.local("pos"), axis=0), axis=1)
    assert np.median(steps) < 0.5 * np.median(np.linalg.norm(np.diff(pos, axis=0), axis=1))


def test_too_small_periodic_box_is_refused():
    scene = Scene(Domain([0, 0, 0], [1, 1, 1], "periodic"))
    scene.add_set(ParticleSet("a", 3, {}, np.random.default_rng(0).uniform(0, 1, (20, 3))))
    scene.neighbour_list("nb", ["a"], 0.45, 0.1)
    with pytest.raises(ValueError, match="shorter than twice"):
        scene.setup()


def test_single_precision_positions():
    rng = np.random.default_rng(9)
    scene = Scene(Domain([0, 0, 0], [4, 4, 4], "periodic"))
    a = scene.add_set(ParticleSet("a", 3, {}, rng.uniform(0, 4, (300, 3)), pos_dtype="float32"))
    nl = scene.neighbour_list("nb", ["a"], 0.6, 0.1, half=True)
    scene.setup()
    assert a["pos"].dtype == np.float32
    expected = expected_entries(scene, "a", "a", nl.range, True)
    listed = listed_entries(scene, nl, "a", "a", expected)
    # float32 rounding may move a pair across the range by ~1e-7: allow only such pairs
    P = a.local("pos").astype(np.float64)
    for pair in listed ^ expected:
        i, j = (int(np.flatnonzero(a.local("id") == x)[0]) for x in tuple(pair)[:2])
        d = scene.domain.minimum_image(P[i] - P[j])
        assert abs(np.linalg.norm(d) - nl.range) < 1e-5


@pytest.mark.parametrize("half", [False, True])
def test_rows_lead_with_entries_surely_inside_the_cutoff(half):
    # Kernels take a row's entries before ``inner`` without a distance test: they must be
    # exactly the entries closer than cutoff - skin at the build (slots index owned and
    # ghost positions alike, so the plain distance between slots is the pair distance).
    scene, nl = make_scene(("periodic", "open", "wall"), half, n_a=1500, cutoff=1.2, skin=0.3)
    d, m = scene.domain, scene.margin
    assert CellGrid(d.lo - m, d.hi + m, m, 2 * 1650).fine > 1  # the column search splits rows
    inner_r = nl.cutoff - nl.skin
    split_rows = 0
    for (s, t), b in nl.blocks.items():
        P, Q = scene[s].arrays["pos"], scene[t].arrays["pos"]
        for i in range(b.start.size - 1):
            lo, hi, mid = b.start[i], b.start[i + 1], b.inner[i]
            assert lo <= mid <= hi
            r = np.linalg.norm(Q[b.index[lo:hi]] - P[i], axis=1)
            assert np.all(r[: mid - lo] < inner_r)
            assert np.all(r[mid - lo:] >= inner_r * (1 - 1e-9))
            split_rows += lo < mid < hi
    assert split_rows > 0  # rows really hold both kinds of entries
