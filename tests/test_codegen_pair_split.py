"""Pair bodies written as gather, compute, scatter (emit.PairSplit) against the one-pass
loop and against an O(N²) reference; the column search's list against its overflow path.

The split form must give the same values to the bit: the same terms, added in the same
order (a pair the body does not reach adds 0.0).
"""

from __future__ import annotations

import numpy as np
import pytest

from ppme_analysis import pipeline
from ppme_analysis.cli.build import load_module
from ppme_analysis.codegen import emit

# a density-like sum (an if/else: two properties, one of them read only by the output) and
# a force reading the neighbour's density: `n` is ghosted, its mirrored term guarded
SPLIT = """
module split_pairs "gather, compute, scatter"
param ρ: [1] = 0.8442
param a: [1] = (4 / ρ)^(1/3)
param rc: [1] = 2.5
param rn: [1] = 1.5
param dt: [1] = 0.002
domain box = [0, 4 a] x [0, 4 a] x [0, 4 a] periodic
particles atoms on lattice(fcc, a) in box:
    v: vector [1] = 0
    f: vector [1] = 0
    n: scalar [1] = 0
    c: scalar [1] = 0
neighbours nb of atoms cutoff rc skin 0.3
init:
    foreach p in atoms:
        p.v = vec(gauss(), gauss(), gauss())
timeloop step dt for 20:
    verlet atoms:
        foreach p in atoms:
            p.n = 0
            p.c = 0
            foreach q in neighbours(p, nb):
                let r2 = (p.pos - q.pos) · (p.pos - q.pos)
                if r2 < rn²:
                    p.n += (1 - r2 / rc²)²
                else:
                    p.c += sqrt(r2)
        foreach p in atoms:
            p.f = 0
            foreach q in neighbours(p, nb):
                let rij = p.pos - q.pos
                let r2 = rij · rij
                p.f -= 0.01 (q.n + p.n) (1 - r2 / rc²) rij
        ∂pos/∂t = v
        ∂v/∂t = f
    every 5 steps:
        output "obs":
            c = mean(p.c for p in atoms)
            n = mean(p.n for p in atoms)
"""


def generated(split: bool) -> str:
    ctx = pipeline.check(SPLIT, "split_pairs.ppme", stop_after="liveness")
    assert not [d for d in ctx.diagnostics if d.severity == "error"]
    if split:
        return emit.generate(ctx, "split_pairs.ppme")
    orig = emit.ModuleGen._split_accumulations
    emit.ModuleGen._split_accumulations = lambda *a, **k: None
    try:
        return emit.generate(ctx, "split_pairs.ppme")
    finally:
        emit.ModuleGen._split_accumulations = orig


@pytest.fixture(scope="module")
def modules():
    src_split, src_one = generated(True), generated(False)
    return (src_split, load_module(src_split, "split_pairs_split"),
            src_one, load_module(src_one, "split_pairs_onepass"))


def brute_force(pos, L, rc, rn):
    d = pos[:, None, :] - pos[None, :, :]
    d -= L * np.round(d / L)
    r2 = (d * d).sum(-1)
    np.fill_diagonal(r2, np.inf)
    inside = r2 < rc * rc
    near = inside & (r2 < rn * rn)
    n = np.where(near, (1 - r2 / rc**2) ** 2, 0.0).sum(1)
    c = np.where(inside & ~near, np.sqrt(np.where(inside, r2, 0.0)), 0.0).sum(1)
    w = np.where(inside, 0.01 * (n[:, None] + n[None, :]) * (1 - r2 / rc**2), 0.0)
    f = -(w[:, :, None] * d).sum(1)
    return n, c, f


def test_split_form_is_generated_for_both_loops_with_guarded_ghost_reaction(modules):
    src_split, _, src_one, _ = modules
    assert "_a_n_atoms_atoms" in src_split and "_a_f_0_atoms_atoms" in src_split
    assert "_a_c_atoms_atoms" in src_split
    assert "_a_" not in src_one
    # n is read across neighbours (ghosted): its mirrored term skips ghost slots
    assert "if j < n_atoms:\n                A_atoms_n[j] += _a_n_atoms_atoms" in src_split


def test_split_matches_brute_force_and_the_one_pass_loop_to_the_bit(modules):
    _, split_mod, _, one_mod = modules
    a, b = split_mod.Simulation(seed=5), one_mod.Simulation(seed=5)
    a.run(10)  # off the lattice (where the forces cancel); step 10 is observed: c is set
    atoms = a.scene.sets["atoms"]
    assert a.scene.lists["nb"].half and a.scene.lists["nb"].long_rows
    L = 4 * (4 / 0.8442) ** (1 / 3)
    n, c, f = brute_force(atoms.local("pos").copy(), L, 2.5, 1.5)
    assert np.abs(atoms.local("n") - n).max() <= 1e-12 * np.abs(n).max()
    assert np.abs(atoms.local("c") - c).max() <= 1e-12 * np.abs(c).max()
    assert np.abs(atoms.local("f") - f).max() <= 1e-12 * np.abs(f).max()
    assert np.abs(f).max() > 1e-3
    b.run(10)
    a.run(20)
    b.run(20)
    assert a.scene.rebuilds == b.scene.rebuilds
    sa, sb = a.scene.sets["atoms"], b.scene.sets["atoms"]
    for prop in ("pos", "v", "f", "n"):
        assert np.array_equal(sa.local(prop), sb.local(prop)), prop
    assert a.rows["obs"] == b.rows["obs"]
