"""The contact tables that travel with migrating particles (ppme_runtime/mpi.py): export by
ids and the remap onto a rebuilt list, against a dictionary reference.

The remap finds a table row (a, b) through the list itself (the row of a's owned slot)
rather than by sorting the table, so these tests cover what that could get wrong: the
other orientation of a same-set pair (with ``swap_sign``), a pair listed twice (with an
owned particle and with its periodic image, the same ids), duplicate rows (the first
wins), rows whose particle is gone, ids far from 0..n (the sorting fallback), and blocks
between two sets (no other orientation). One rank, no MPI needed.
"""

import numpy as np
import pytest

from ppme_runtime import Domain, ParticleSet, Scene


def _scene(seed, first_id=0, swap_sign=-1.0):
    rng = np.random.default_rng(seed)
    scene = Scene(Domain([0, 0, 0], [3, 3, 3], ("periodic", "periodic", "open")))
    scene.add_set(ParticleSet("a", 3, {}, rng.uniform(0, 3, (220, 3)), first_id=first_id))
    scene.add_set(ParticleSet("w", 3, {}, rng.uniform(0, 3, (40, 3)), immobile=True,
                              first_id=first_id + 10_000))
    scene.neighbour_list("nb", ["a", "w"], 0.5, 0.1, half=True)
    scene.contact("ut", "nb", components=3, init=(0.0, 0.5, 0.0), swap_sign=swap_sign)
    scene.setup()
    return scene, rng


def _reference(scene, table, swap_sign, init):
    """Expected (values, touch) of every block entry, by dictionary look-ups in table order
    (the first row of a key wins)."""
    out = {}
    cs = scene.contacts["ut"]
    for key in cs.nlist.blocks:
        first = {}
        if key in table:
            for i, j, v in zip(*table[key]):
                first.setdefault((int(i), int(j)), np.asarray(v, float))
        idi, idj = cs.nlist.pairs(scene.sets, *key)
        vals = np.tile(init, (idi.size, 1))
        touch = np.zeros(idi.size, np.uint8)
        for k, (i, j) in enumerate(zip(idi, idj)):
            if (int(i), int(j)) in first:
                vals[k] = first[(int(i), int(j))]
                touch[k] = 1
            elif key[0] == key[1] and (int(j), int(i)) in first:
                vals[k] = swap_sign * first[(int(j), int(i))]
                touch[k] = 1
        out[key] = (vals, touch)
    return out


def _table_with_both_orientations(scene, rng, first_id):
    """A table of random touching contacts, some stored from the other side, some twice
    (different values: only the first may be used), plus rows of particles that are gone."""
    cs = scene.contacts["ut"]
    table = {}
    for key in cs.nlist.blocks:
        idi, idj = cs.nlist.pairs(scene.sets, *key)
        pick = rng.random(idi.size) < 0.6
        i, j = idi[pick].copy(), idj[pick].copy()
        if key[0] == key[1]:
            flip = rng.random(i.size) < 0.3  # the state as seen from j
            i[flip], j[flip] = j[flip].copy(), i[flip].copy()
        vals = rng.normal(size=(i.size, 3))
        dup = rng.random(i.size) < 0.1
        gone = first_id + np.array([300, 301])  # ids no particle has
        table[key] = (np.concatenate([i, i[dup], gone]), np.concatenate([j, j[dup], gone[::-1]]),
                      np.concatenate([vals, vals[dup] + 100.0, rng.normal(size=(2, 3))]))
    return table


@pytest.mark.parametrize("first_id", [0, 5_000_000])  # compact ids, then the sorting fallback
@pytest.mark.parametrize("swap_sign", [-1.0, 1.0])
def test_remap_matches_a_dictionary_reference(first_id, swap_sign):
    scene, rng = _scene(3, first_id, swap_sign)
    a = scene["a"]
    table = _table_with_both_orientations(scene, rng, first_id)
    # move the particles a little and reorder them, so the slots and the list change
    a["pos"][:a.n_local] += rng.normal(scale=0.05, size=(a.n_local, 3))
    a.permute(rng.permutation(a.n_local))
    scene.rebuild(tables={"ut": {k: tuple(np.copy(x) for x in t) for k, t in table.items()}})
    cs = scene.contacts["ut"]
    want = _reference(scene, table, swap_sign, cs.init)
    assert a.n_ghost > 0  # periodic images: pairs listed from both sides
    checked = 0
    for key, (vals, touch) in want.items():
        got_v, got_t = cs.block(*key)
        np.testing.assert_array_equal(got_t, touch)
        np.testing.assert_array_equal(got_v, vals)
        checked += int(touch.sum())
    assert checked > 100


def test_export_returns_the_touching_entries_in_list_order():
    scene, rng = _scene(4)
    cs = scene.contacts["ut"]
    for key in cs.nlist.blocks:
        v, t = cs.block(*key)
        t[:] = rng.random(t.size) < 0.5
        v[:] = rng.normal(size=v.shape)
    table = cs.export(scene.sets)
    for key in cs.nlist.blocks:
        idi, idj = cs.nlist.pairs(scene.sets, *key)
        v, t = cs.block(*key)
        sel = t.astype(bool)
        np.testing.assert_array_equal(table[key][0], idi[sel])
        np.testing.assert_array_equal(table[key][1], idj[sel])
        np.testing.assert_array_equal(table[key][2], v[sel])
    # a remap of the export onto the same list restores every touching entry exactly; an
    # entry that did not touch takes its pair's state from the other side when the pair is
    # listed twice (periodic images), else the initial state
    before = {k: (cs.values[k].copy(), cs.touch[k].copy()) for k in cs.nlist.blocks}
    cs.remap(scene.sets, table)
    want = _reference(scene, table, cs.swap_sign, cs.init)
    for key, (v, t) in before.items():
        assert np.all(cs.touch[key][t == 1] == 1)
        np.testing.assert_array_equal(cs.values[key][t == 1], v[t == 1])
        np.testing.assert_array_equal(cs.touch[key], want[key][1])
        np.testing.assert_array_equal(cs.values[key], want[key][0])
