"""MPI domain decomposition (ppme_runtime/mpi.py): small versions of the three scenes on
1 and 2 ranks, a brute-force check of the ghost layers on 2-4 ranks, DEM contacts across
the rank boundary, the collective non-finite check, a killed rank, parallel VTK output.

Every multi-rank run is a subprocess under the venv's ``mpiexec`` with a timeout, so plain
``pytest`` runs these tests. The 2-rank runs sum neighbour contributions in another order
than the 1-rank run (other slots for the same neighbours), so pair-sum results are compared
with tolerances (they agree to ~1e-14 here); the grid stencil is bit-identical.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.mpi

HERE = Path(__file__).resolve().parent
RUNNER = HERE / "mpi_runner.py"
GHOSTS = HERE / "mpi_ghost_check.py"
GRIDS = HERE / "mpi_grid_check.py"


def _mpiexec() -> str | None:
    cand = Path(sys.executable).parent / "mpiexec"
    return str(cand) if cand.exists() else shutil.which("mpiexec")


MPIEXEC = _mpiexec()
try:
    import importlib.util

    HAVE_MPI4PY = importlib.util.find_spec("mpi4py") is not None
except ImportError:  # pragma: no cover
    HAVE_MPI4PY = False
needs_mpi = pytest.mark.skipif(MPIEXEC is None or not HAVE_MPI4PY,
                               reason="needs mpi4py and mpiexec (pip install 'ppme[mpi]')")


def _env():
    env = dict(os.environ)
    env.pop("PMI_RANK", None)
    env.pop("PMI_SIZE", None)
    env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_scene(tmp: Path, scene: str, ranks: int, steps: int, *extra: str,
              timeout: float = 240) -> dict:
    out = tmp / f"{scene}_{ranks}.npz"
    cmd = [sys.executable, str(RUNNER), scene, "--steps", str(steps), "--out", str(out), *extra]
    if ranks > 1:
        cmd = [MPIEXEC, "-n", str(ranks), *cmd]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env(),
                       cwd=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    with np.load(out) as z:
        data = {k: z[k] for k in z.files}
    data["stats"] = json.loads(str(data["stats"]))
    return data


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("mpi")


def _pair(work, scene, steps, *extra):
    one = run_scene(work, scene, 1, steps, *extra)
    two = run_scene(work, scene, 2, steps, *extra)
    return one, two


@pytest.fixture(scope="module")
def lj(work):
    return _pair(work, "lennard_jones", 200)


@pytest.fixture(scope="module")
def gs(work):
    return _pair(work, "gray_scott", 200, "--frames", str(work / "gs_frames"))


@pytest.fixture(scope="module")
def dem(work):
    # dt 4e-4 s (stable: the collision time is ~0.035 s) so that in 500 steps the grains
    # slide far enough to cross the cut between the two ranks
    return _pair(work, "dem_avalanche", 500, "--param", "dt=4e-4", "--contacts")


def _same_particles(one, two):
    # none lost, none duplicated, at every step: global counts and id checksums
    np.testing.assert_array_equal(one["counts"], two["counts"])
    np.testing.assert_array_equal(one["id_sums"], two["id_sums"])
    np.testing.assert_array_equal(one["id_sq"], two["id_sq"])
    np.testing.assert_array_equal(one["final_id"], two["final_id"])
    assert np.unique(two["final_id"]).size == two["final_id"].size


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300))


def _migrated(two):
    return sum(r["migrated"] for r in two["stats"]["ranks"])


@needs_mpi
def test_lennard_jones_one_vs_two_ranks(lj):
    one, two = lj
    _same_particles(one, two)
    assert one["counts"][0] == 864 and one["counts"].size == 201
    assert _migrated(two) > 20  # atoms crossed the cuts (and the periodic seam)
    box = 6 * (4 / 0.8442) ** (1 / 3)
    np.testing.assert_allclose(two["final_pos"], one["final_pos"], rtol=0, atol=1e-10 * box)
    np.testing.assert_allclose(two["final_v"], one["final_v"], rtol=0,
                               atol=1e-10 * np.abs(one["final_v"]).max())
    for k in ("kinetic", "potential", "total"):
        assert _rel(one[f"obs_thermo_{k}"], two[f"obs_thermo_{k}"]) < 1e-10, k
    # the state changed over the run (a comparison of two frozen states would be empty)
    assert abs(one["obs_thermo_potential"][-1] - one["obs_thermo_potential"][0]) > 0.1


@needs_mpi
def test_gray_scott_one_vs_two_ranks(gs):
    one, two = gs
    _same_particles(one, two)
    np.testing.assert_array_equal(two["final_pos"], one["final_pos"])
    for k in ("U", "V"):
        assert _rel(one[f"final_{k}"], two[f"final_{k}"]) < 1e-10, k
        # the grid stencil sums in the same order on every rank: bit-identical
        np.testing.assert_array_equal(one[f"final_{k}"], two[f"final_{k}"])
    for k in ("mean_U", "mean_V"):
        assert _rel(one[f"obs_gs_mean_{k}"], two[f"obs_gs_mean_{k}"]) < 1e-10
    assert np.ptp(one["final_V"]) > 1e-3  # the pattern grew


@needs_mpi
def test_dem_one_vs_two_ranks(dem):
    one, two = dem
    _same_particles(one, two)
    assert one["counts"][0] == 225
    assert _migrated(two) > 5
    assert sum(r["contacts_migrated"] for r in two["stats"]["ranks"]) > 5
    for k in ("kinetic", "com"):
        assert _rel(one[f"obs_observables_{k}"], two[f"obs_observables_{k}"]) < 1e-8, k
    np.testing.assert_array_equal(one["obs_observables_lost"], two["obs_observables_lost"])
    assert one["obs_observables_kinetic"][-1] > 1e-6  # the grains did move


@needs_mpi
def test_dem_contact_across_the_rank_boundary_keeps_its_displacement(dem):
    """The contact table (pair ids, u_t) at every step on 2 ranks equals the 1-rank one:
    contacts that straddle the cut, and contacts whose grain migrated while touching, keep
    their tangential displacement (neither reset nor counted twice)."""
    one, two = dem

    def canonical(c):
        # a half list keeps a pair in either orientation, u_t(j, i) = -u_t(i, j); a pair
        # that straddles the cut is kept by both ranks (each computes it for its own grain)
        c = c.copy()
        swap = (c[:, 3] == 0) & (c[:, 1] > c[:, 2])
        c[swap, 1], c[swap, 2] = c[swap, 2], c[swap, 1].copy()
        c[swap, 4:7] *= -1
        return c[np.lexsort((c[:, 3], c[:, 2], c[:, 1], c[:, 0]))]

    a, b = canonical(one["contacts"]), canonical(two["contacts"])
    scale = np.abs(a[:, 4:7]).max()
    assert scale > 1e-4

    def unique(c):
        # both sides of a pair listed twice hold the same state; keep one
        same_key = np.all(c[1:, :4] == c[:-1, :4], axis=1)
        np.testing.assert_allclose(c[1:][same_key, 4:7], c[:-1][same_key, 4:7], rtol=0,
                                   atol=1e-10 * scale)
        return c[np.concatenate([[True], ~same_key])], int(same_key.sum())

    # on one rank only pairs across the periodic seam are listed from both sides
    a_unique, a_twice = unique(a)
    b_unique, b_twice = unique(b)
    assert b_twice > a_twice + 100  # pairs straddling the cut, seen from both ranks
    assert a_unique.shape == b_unique.shape  # no contact lost or created at any step
    np.testing.assert_array_equal(a_unique[:, :4], b_unique[:, :4])
    np.testing.assert_allclose(b_unique[:, 4:7], a_unique[:, 4:7], rtol=0, atol=1e-10 * scale)
    # which of these contacts straddled the boundary, or moved with a migrating grain
    ids = one["final_id"]
    owners = two["owners"]  # rank of each grain (ordered by id) at each step
    grain = b_unique[b_unique[:, 3] == 0]
    step = grain[:, 0].astype(int)
    col_i = np.searchsorted(ids, grain[:, 1].astype(int))
    col_j = np.searchsorted(ids, grain[:, 2].astype(int))
    touching = np.linalg.norm(grain[:, 4:7], axis=1) > 0
    straddle = (owners[step, col_i] != owners[step, col_j]) & touching
    migrated = (step > 0) & (owners[step, col_i] != owners[np.maximum(step - 1, 0), col_i]) \
        & touching
    assert straddle.sum() > 100
    assert migrated.sum() > 5
    # a migrated contact was there the step before, with a displacement it carried along
    prev = {(int(s), int(i), int(j)): v for s, i, j, v in
            zip(grain[:, 0], grain[:, 1], grain[:, 2], grain[:, 4:7])}
    for s, i, j in grain[migrated][:, :3].astype(int):
        assert (s - 1, i, j) in prev and np.linalg.norm(prev[(s - 1, i, j)]) > 0
    # ...and rows did travel between the ranks
    assert sum(r["contacts_migrated"] for r in two["stats"]["ranks"]) > 5


@needs_mpi
@pytest.mark.parametrize("ranks,boundaries", [(2, "periodic,periodic,periodic"),
                                              (3, "wall,periodic,periodic"),
                                              (4, "periodic,wall,open")])
def test_ghost_layers_match_brute_force(ranks, boundaries, work):
    p = subprocess.run([MPIEXEC, "-n", str(ranks), sys.executable, str(GHOSTS), boundaries],
                       capture_output=True, text=True, timeout=120, env=_env(), cwd=work)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith(f"OK ranks={ranks}"), p.stdout
    migrated = int(p.stdout.split("migrated=")[1].split()[0])
    assert migrated > 0


@needs_mpi
@pytest.mark.parametrize("ranks,boundaries,shape", [(2, "wall,wall", "40x30"),
                                                    (4, "wall,periodic", "40x30"),
                                                    (3, "periodic,open,periodic", "12x10x8")])
def test_grid_stencil_blocks_match_the_whole_grid(ranks, boundaries, shape, work):
    """MPIGridStencil (halo exchange + the same formulas) equals GridStencil bit for bit,
    one-sided stencils at physical sides included."""
    p = subprocess.run([MPIEXEC, "-n", str(ranks), sys.executable, str(GRIDS), boundaries, shape],
                       capture_output=True, text=True, timeout=120, env=_env(), cwd=work)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith(f"OK ranks={ranks}"), p.stdout
    assert int(p.stdout.split("halo_bytes=")[1]) > 0


@needs_mpi
@pytest.mark.parametrize("scene,when,set_name", [
    ("lennard_jones", "t = 0.025", "atoms"),  # the verdict rides on the next step's _sync
    ("gray_scott", "t = 5", "c"),             # no lists: its own nonblocking reduction
])
def test_nonfinite_on_one_rank_stops_all_ranks_with_the_same_message(work, scene, when,
                                                                      set_name):
    out = work / f"nan_{scene}.npz"
    p = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(RUNNER), scene,
                        "--steps", "20", "--nan-at", "5", "--nan-rank", "1", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, env=_env(), cwd=work)
    assert p.returncode == 0, p.stdout + p.stderr
    msgs = [Path(f"{out}.err.{r}").read_text() for r in (0, 1)]
    assert msgs[0] == msgs[1]
    assert msgs[0].startswith(f"non-finite value at step 5 ({when}): particle id ")
    assert f"of set '{set_name}'" in msgs[0]


@needs_mpi
def test_killing_one_rank_stops_the_run_on_all_ranks(work):
    pidfile = work / "kill.pid"
    for r in (0, 1):
        Path(f"{pidfile}.{r}").unlink(missing_ok=True)
    proc = subprocess.Popen([MPIEXEC, "-n", "2", sys.executable, str(RUNNER), "lennard_jones",
                             "--steps", "100000", "--timing", "--pidfile", str(pidfile),
                             "--out", str(work / "kill.npz")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=work)
    try:
        deadline = time.monotonic() + 120
        while not all(Path(f"{pidfile}.{r}").exists() for r in (0, 1)):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the ranks never started stepping"
            time.sleep(0.2)
        time.sleep(1.0)
        pids = [int(Path(f"{pidfile}.{r}").read_text()) for r in (0, 1)]
        os.kill(pids[1], signal.SIGKILL)
        t0 = time.monotonic()
        rc = proc.wait(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc != 0
    assert elapsed < 10, f"the other rank ran on for {elapsed:.1f} s"
    with pytest.raises(ProcessLookupError):  # rank 0 is gone too
        for _ in range(50):
            os.kill(pids[0], 0)
            time.sleep(0.1)


@needs_mpi
def test_an_error_on_one_rank_aborts_every_rank(work):
    """An uncaught exception on one rank must not leave the other waiting in a collective:
    the job aborts (MPI_Abort) with the traceback shown."""
    t0 = time.monotonic()
    p = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(RUNNER), "lennard_jones",
                        "--steps", "100000", "--raise-at", "5", "--nan-rank", "1",
                        "--out", str(work / "raise.npz")],
                       capture_output=True, text=True, timeout=120, env=_env(), cwd=work)
    assert p.returncode != 0
    assert "deliberate failure on rank 1 only" in p.stderr
    assert time.monotonic() - t0 < 60  # far less than 100000 steps


@needs_mpi
def test_parallel_frames_open_as_one_dataset(gs, work):
    """Each frame is one .vtu per rank plus a .pvtu index; VTK reads the index as the
    whole grid, with the same values as the 1-rank state."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    one, two = gs
    frames = work / "gs_frames"
    index = frames / "gs_000200.pvtu"
    assert (frames / "gs_000200_r0.vtu").exists() and (frames / "gs_000200_r1.vtu").exists()
    assert "gs_000200.pvtu" in (frames / "gs.pvd").read_text()
    reader = vtk.vtkXMLPUnstructuredGridReader()
    reader.SetFileName(str(index))
    reader.Update()
    grid = reader.GetOutput()
    assert grid.GetNumberOfPoints() == 48 * 48
    ids = vtk_to_numpy(grid.GetPointData().GetArray("id"))
    u = vtk_to_numpy(grid.GetPointData().GetArray("U"))
    order = np.argsort(ids)
    np.testing.assert_array_equal(ids[order], one["final_id"])
    np.testing.assert_array_equal(u[order], one["final_U"])
    balance = (frames / "balance.csv").read_text().splitlines()
    assert balance[0].startswith("step,time,imbalance") and len(balance) == 4


def test_one_rank_path_does_not_import_mpi4py(tmp_path):
    """A plain run (and the linter) never import mpi4py."""
    code = (
        "import sys\n"
        f"sys.path.insert(0, {str(HERE)!r})\n"
        "from pathlib import Path\n"
        "import mpi_runner\n"
        f"Sim = mpi_runner.load_simulation('gray_scott', Path({str(tmp_path)!r}), G=16)\n"
        "sim = Sim({}, None, 0)\n"
        "sim.run(3)\n"
        "from ppme_analysis.cli import lint\n"
        "assert 'mpi4py' not in sys.modules, 'mpi4py was imported'\n"
        "print('clean')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=_env(), cwd=tmp_path)
    assert p.returncode == 0 and "clean" in p.stdout, p.stdout + p.stderr


def test_quantile_cuts_split_a_lattice_between_planes():
    from ppme_runtime.mpi import _quantile_cuts

    x = np.repeat(np.arange(10) * 0.5, 7)  # 10 planes of 7 points
    cut = _quantile_cuts(x, 2, 0.0, 5.0)
    assert cut.tolist() == [2.25]
    assert (x < cut[0]).sum() == 35
    # 9 planes cannot be halved: the cut still falls between two planes
    y = np.repeat(np.arange(9) * 1.0, 3)
    c = _quantile_cuts(y, 2, 0.0, 9.0)[0]
    assert c in (3.5, 4.5)
    cuts = _quantile_cuts(np.linspace(0, 1, 1201), 3, 0.0, 1.0)
    counts = np.histogram(np.linspace(0, 1, 1201), [-1, *cuts, 2])[0]
    assert counts.max() - counts.min() <= 1


def test_decomposition_owner_matches_its_boxes():
    from ppme_runtime import Domain
    from ppme_runtime.mpi import Decomposition

    dom = Domain([0, 0, 0], [4, 3, 2], ("periodic", "wall", "open"))
    dec = Decomposition(dom, [2, 3, 1], [[1.5], [1.0, 2.0], []])
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.5, -0.5, -0.5], [4.0, 3.5, 2.5], (2000, 3))
    pts[:, 0] %= 4.0  # positions are wrapped on the periodic axis at a rebuild
    own = dec.owner(pts)
    for r in range(6):
        lo, hi = dec.box(r)
        inside = np.all((pts >= lo) & (pts < hi), axis=1)
        np.testing.assert_array_equal(inside, own == r)
    # outer sides of non-periodic axes are unbounded, periodic ones end at the domain
    lo, hi = dec.box(0)
    assert lo[0] == 0.0 and lo[1] == -np.inf and hi[2] == np.inf


class _RankOf:
    """What ``MPIExchange`` asks of a communicator before any message: rank and size."""

    def __init__(self, rank, size):
        self.rank, self.size = rank, size

    def Get_rank(self):
        return self.rank

    def Get_size(self):
        return self.size


@pytest.mark.parametrize("boundaries,size,n,margin", [
    (("periodic", "periodic", "periodic"), 2, 3000, 0.9),
    (("periodic", "wall", "periodic"), 3, 1200, 1.4),
    (("wall", "open", "periodic"), 4, 800, 0.6),
    # a small box and a wide margin: most particles have several images (more hits than
    # the first guess of the arrays holds, so the scan grows them)
    (("periodic", "periodic", "periodic"), 2, 300, 1.9),
])
def test_ghost_slots_match_every_image_of_every_particle(boundaries, size, n, margin):
    """``_ghost_slots`` (the build's numba search, which visits only the images a particle
    can have) against all 3^P images of every owned particle tested against every rank's
    widened box, in the ghost-slot order: rank, then image, then slot."""
    from ppme_runtime import Domain
    from ppme_runtime.mpi import Decomposition, MPIExchange, _ghost_slots

    dom = Domain([0, 0, 0], [6.0, 5.0, 4.0], boundaries)
    rng = np.random.default_rng(11)
    pts = rng.uniform(dom.lo, dom.hi, (n, 3))
    dec = Decomposition.from_points(dom, size, pts)
    shifts = None
    for me in range(size):
        ex = MPIExchange(dom, _RankOf(me, size), dec)
        shifts = np.array(ex.shifts)
        own = np.ascontiguousarray(pts[dec.owner(pts) == me])
        boxes = [dec.box(r) for r in range(size)]
        box_lo = np.array([b[0] for b in boxes])
        box_hi = np.array([b[1] for b in boxes])
        slots, shift, scount = _ghost_slots(
            own, own.shape[0], box_lo[me], box_hi[me], dom.lo.astype(float),
            dom.hi.astype(float), margin, shifts, ex.periodic_axes, ex.image_of, box_lo,
            box_hi, me)
        expect = []  # (rank, image, slot)
        for r in range(size):
            for k, s in enumerate(shifts):
                if r == me and k == 0:
                    continue
                x = own + s
                inside = np.all((x >= box_lo[r] - margin) & (x < box_hi[r] + margin), axis=1)
                expect += [(r, k, int(i)) for i in np.flatnonzero(inside)]
        expect.sort()
        assert slots.tolist() == [i for _, _, i in expect]
        np.testing.assert_array_equal(shift, shifts[[k for _, k, _ in expect]].reshape(-1, 3))
        assert scount.tolist() == [sum(1 for e in expect if e[0] == r) for r in range(size)]
    if n == 300:
        assert slots.size > 2 * own.shape[0]  # the growth path ran


@needs_mpi
def test_split_axis_is_chosen_by_particle_counts(tmp_path):
    """A dense stripe across the longest axis: cutting that axis (the length rule) would put
    the stripe in both ranks' ghost layers; ``least_loaded`` cuts the other axis. The
    per-rank counts of owned particles plus ghosts are checked against a brute-force count
    over the periodic images. (A subprocess: MPI.Compute_dims initialises MPI.)"""
    code = r'''
import itertools
import numpy as np
from ppme_runtime import Domain
from ppme_runtime.mpi import Decomposition
dom = Domain([0, 0], [10, 6], ("wall", "periodic"))
rng = np.random.default_rng(5)
pts = np.concatenate([rng.uniform([0, 0], [10, 6], (600, 2)),
                      rng.uniform([4.8, 0], [5.2, 6], (600, 2))])  # the stripe at x = 5
margin = 0.5
by_length = Decomposition.from_points(dom, 2, pts)
chosen = Decomposition.least_loaded(dom, 2, pts, margin)

def brute(dec):
    out = []
    for r in range(2):
        lo, hi = dec.box(r)
        n = 0
        for p in pts:
            for dy in (-6.0, 0.0, 6.0):
                q = p + np.array([0.0, dy])
                n += bool(np.all(q >= lo - margin) and np.all(q < hi + margin))
        out.append(n)
    return out

for dec in (by_length, chosen):
    assert dec.particles_with_ghosts(pts, margin).tolist() == brute(dec), dec
import json
print(json.dumps([by_length.dims, chosen.dims, max(brute(by_length)), max(brute(chosen))]))
'''
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=_env(), cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    len_dims, chosen_dims, len_load, chosen_load = json.loads(p.stdout)
    assert len_dims == [2, 1]      # the longest axis, x, through the stripe
    assert chosen_dims == [1, 2]   # the counts say: cut y
    assert chosen_load < 0.8 * len_load
