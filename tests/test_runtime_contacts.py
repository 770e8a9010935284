"""Per-contact state lifetimes through Verlet rebuilds, reordering and removal.

The "kernel" of this test counts, per contact, the steps its pair has been within the
cut-off. An independent reference tracks the same count in a dict keyed by particle ids
from an O(N²) minimum-image search; both must agree at every step.
"""

import numpy as np
import pytest

from ppme_runtime import Domain, ParticleSet, PropSpec, Scene, brute_force_pairs


def run(half, steps=120, seed=5):
    rng = np.random.default_rng(seed)
    hi = np.array([4.0, 4.0, 4.0])
    domain = Domain([0, 0, 0], hi, ("periodic", "periodic", "open"))
    scene = Scene(domain)
    a = scene.add_set(ParticleSet("a", 3, {"v": PropSpec("vector")}, rng.uniform(0, 1, (250, 3)) * hi))
    b = scene.add_set(ParticleSet("b", 3, {}, rng.uniform(0, 1, (60, 3)) * hi, immobile=True,
                                  first_id=1000))
    a.local("v")[:] = rng.normal(scale=0.6, size=(a.n_local, 3))
    nl = scene.neighbour_list("nb", ["a", "b"], cutoff=0.5, skin=0.1, half=half)
    cs = scene.contact("count", "nb", components=2, init=(0.0, 7.0))
    scene.setup()
    ref: dict[tuple[int, int], float] = {}
    dt = 0.02
    max_count = 0
    for step in range(steps):
        # the kernel: expire pairs beyond the cut-off, count the touching ones
        cs.expire(scene.sets)
        for key in nl.blocks:
            v, t = cs.block(*key)
            v[t == 1, 0] += 1
        # the reference, by brute force over minimum images
        now = {}
        for s, tname in nl.blocks:
            P, Q = scene[s].local("pos"), scene[tname].local("pos")
            for i, j in brute_force_pairs(P, Q, nl.cutoff, domain, same=(s == tname)):
                key = (int(scene[s].local("id")[i]), int(scene[tname].local("id")[j]))
                now[key] = ref.get(key, 0.0) + 1
        ref = now
        # compare: every touching entry holds the reference count; every contact is held
        seen = set()
        for key in nl.blocks:
            idi, idj = nl.pairs(scene.sets, *key)
            v, t = cs.block(*key)
            for a_id, b_id, val, touch in zip(idi, idj, v, t):
                pair = (int(a_id), int(b_id))
                if touch:
                    assert val[0] == ref[pair], (step, pair)
                    assert val[1] == 7.0
                    seen.add(pair)
                else:
                    assert val[0] == 0.0 and val[1] == 7.0  # dropped state is the initial value
        for pair in ref:
            assert pair in seen or (half and pair[::-1] in seen), (step, pair)
        max_count = max(max_count, max(ref.values(), default=0))
        # move, then the rebuild cycle
        n = a.n_local
        a["pos"][:n] += dt * a["v"][:n]
        if not scene.maybe_rebuild():
            scene.update_ghosts("a", ("pos",))
    return scene, max_count


@pytest.mark.parametrize("half", [False, True])
def test_contact_state_follows_pairs_through_rebuilds(half):
    scene, max_count = run(half)
    assert scene.rebuilds > 10  # many rebuilds (each one reorders the particles by cell)
    assert scene["a"].removed > 0  # particles left through the open z sides
    steps_per_rebuild = 120 / scene.rebuilds
    assert max_count > 3 * steps_per_rebuild  # some contacts outlived several rebuilds


def test_export_and_remap_restore_state_after_permutation():
    """A contact table survives an arbitrary reordering of the owned particles."""
    rng = np.random.default_rng(2)
    scene = Scene(Domain([0, 0], [3, 3], "periodic"))
    a = scene.add_set(ParticleSet("a", 2, {}, rng.uniform(0, 3, (200, 2))))
    nl = scene.neighbour_list("nb", ["a"], 0.4, 0.05)
    cs = scene.contact("s", "nb", 1)
    scene.setup()
    cs.expire(scene.sets)
    v, t = cs.block("a", "a")
    idi, idj = nl.pairs(scene.sets, "a", "a")
    v[:, 0] = np.where(t == 1, idi * 1000.0 + idj, 0.0)  # a value that names its pair
    scene.sort_by_cell = False
    ids_before = a.local("id").copy()
    scene.reorder("a", rng.permutation(a.n_local))
    assert not np.array_equal(a.local("id"), ids_before)  # the slots did change
    v, t = cs.block("a", "a")
    idi, idj = nl.pairs(scene.sets, "a", "a")
    assert t.sum() > 50
    np.testing.assert_array_equal(v[t == 1, 0], (idi * 1000.0 + idj)[t == 1])
