"""What a generated simulation module builds on: the step cycle, buffers, output, CLI.

A generated module defines ``class Simulation(SimulationBase)`` with ``make_params``,
``build_scene``, ``init``, ``advance`` (one step of the timeloop), ``observe`` (the ``every``
blocks) and its numba kernels; everything that is the same for every scene lives here.
"""

from __future__ import annotations

import argparse
import math
import sys
import time as _time
from pathlib import Path

import numpy as np
from numba import njit

from .checks import check_finite
from .operators import DCPSE, GridStencil
from .output import CSVSeries, FrameWriter, write_png
from .scene import Scene

# rk4: (the fraction of dt at which a stage's state is taken, its weight in the sum)
RK4_TABLEAU = ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0))


class SceneSetupError(ValueError):
    """A scene that cannot be set up (a param without a value, an empty domain ...)."""


@njit(cache=True)
def _axpy_flat(y, x, a):
    for i in range(y.size):
        y[i] += a * x[i]


def axpy(y: np.ndarray, x: np.ndarray, a: float, n: int) -> None:
    """``y[:n] += a * x[:n]`` in place (rows are contiguous: arrays are C-ordered)."""
    _axpy_flat(y[:n].reshape(-1), x[:n].reshape(-1), float(a))


@njit(cache=True)
def _lincomb_flat(y, y0, x, a):
    for i in range(y.size):
        y[i] = y0[i] + a * x[i]


def lincomb(y: np.ndarray, y0: np.ndarray, x: np.ndarray, a: float, n: int) -> None:
    """``y[:n] = y0[:n] + a * x[:n]`` without temporaries (rk4 stages)."""
    _lincomb_flat(y[:n].reshape(-1), y0[:n].reshape(-1), x[:n].reshape(-1), float(a))


def allreduce_tuple(values, op: str, comm=None) -> tuple:
    values = tuple(float(v) for v in values)
    if comm is None:
        return values
    from mpi4py import MPI

    mpi_op = {"sum": MPI.SUM, "mean": MPI.SUM, "min": MPI.MIN, "max": MPI.MAX}[op]
    return tuple(comm.allreduce(v, op=mpi_op) for v in values)


class Buffers(dict):
    """Scratch arrays (derived operator fields, right sides) sized to their set's capacity;
    reallocated (keeping their contents) when a rebuild grows the set."""

    def __init__(self, sim: "SimulationBase", spec: dict):
        super().__init__()
        self.sim = sim
        self.spec = spec  # name -> (set name, components)

    def __getitem__(self, name: str) -> np.ndarray:
        set_name, comps = self.spec[name]
        cap = self.sim.scene.sets[set_name].capacity
        arr = dict.get(self, name)
        if arr is None or arr.shape[0] < cap:
            new = np.zeros((cap, comps) if comps > 1 else (cap,))
            if arr is not None:
                new[: arr.shape[0]] = arr
            dict.__setitem__(self, name, new)
            arr = new
        return arr


class Operators(dict):
    """∇², ∇, ∂/∂x per set: the exact grid stencil for a set created on a grid, DC-PSE
    (weights recomputed after the particles move) otherwise."""

    def __init__(self, sim: "SimulationBase"):
        super().__init__()
        self.sim = sim
        self._stamp: dict[str, tuple] = {}

    def __getitem__(self, set_name: str):
        scene = self.sim.scene
        ps = scene.sets[set_name]
        op = dict.get(self, set_name)
        if op is None:
            if ps.grid_shape is not None and self.sim.parallel:
                from .mpi import grid_stencil

                op = grid_stencil(self.sim, ps)  # this rank's block, with a halo exchange
            elif ps.grid_shape is not None:
                op = GridStencil.for_set(ps, scene.domain)
            else:
                eps = None
                if self.sim.parallel:
                    # the mean spacing of the whole set, not of this rank's part
                    from .reductions import count

                    vol = float(np.prod(scene.domain.length))
                    eps = (vol / max(count(ps, self.sim.comm), 1)) ** (1.0 / ps.dim)
                op = DCPSE(scene, set_name, f"_dcpse_{set_name}", eps=eps)
            dict.__setitem__(self, set_name, op)
        if isinstance(op, DCPSE):
            stamp = (scene.rebuilds, self.sim.step, ps.n_local)
            if self._stamp.get(set_name) != stamp:
                op.compute()
                self._stamp[set_name] = stamp
        return op


class SimulationBase:
    name = "scene"
    state: dict = {}
    dcpse_sets: list = []
    buffers: dict = {}

    def __init__(self, params: dict | None = None, out_dir=None, seed: int = 0, comm=None):
        # under MPI the scene is built and initialised replicated (one-rank semantics, the
        # same seed everywhere), then split over the ranks: see ppme_runtime/mpi.py
        parallel = comm is not None and comm.Get_size() > 1
        self.parallel = parallel
        self.comm = None if parallel else comm
        self.rank = 0 if comm is None else comm.Get_rank()
        self.seed_base = seed
        self.scene: Scene | None = None
        self.dt = None
        self.P = self.make_params(dict(params or {}))
        self.dt = float(self.time_step())
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise SceneSetupError(f"the time step must be positive and finite, got {self.dt}")
        self.step = 0
        self.time = 0.0
        self.flags: dict = {}
        self.cut2: dict = {}
        self.writers: dict = {}
        self.series: dict = {}
        self.out_dir = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        if hasattr(self, "load_externs"):
            self.load_externs()
        self.seed(seed if parallel else seed + self.rank)
        self.scene = self.build_scene()
        self.scene.setup()
        self.buf = Buffers(self, {k: _spec(v) for k, v in self.buffers.items()})
        self.ops = Operators(self)
        self.init()
        if parallel:
            from .mpi import go_parallel

            self.comm = comm
            go_parallel(self, comm)

    # ---- pieces generated code calls
    def new_scene(self, domain, sort_by_cell: bool = True) -> Scene:
        return Scene(domain, sort_by_cell=sort_by_cell)

    def add_dcpse_list(self, scene: Scene, set_name: str) -> None:
        ps = scene.sets[set_name]
        vol = float(np.prod(scene.domain.length))
        h = (vol / max(ps.n_local, 1)) ** (1.0 / ps.dim)
        scene.neighbour_list(f"_dcpse_{set_name}", [set_name], 3.1 * h, 0.5 * h, half=False,
                             sources=[set_name])

    def _sync(self) -> None:
        """Before a loop that reads neighbours: rebuild if particles moved far enough,
        else refresh the ghost copies of what is read across neighbours."""
        sc = self.scene
        if not sc.lists:
            return
        if self.parallel:
            from .mpi import sync_parallel

            sync_parallel(self)  # one reduction per step, overlapped with the ghost refresh
            return
        if not sc.maybe_rebuild():
            for name, ps in sc.sets.items():
                if not ps.immobile:
                    sc.update_ghosts(name, ("pos",) + tuple(sorted(ps.ghosted)))

    def _sync_grid(self, set_name: str, arrays: dict | None = None) -> None:
        """Before a kernel that applies a grid stencil inline: refresh the halo rows of the
        arrays it reads (``{property: array}``, default the set's ghosted properties); a
        no-op on one rank (see ppme_runtime/mpi.py)."""
        if self.parallel:
            ps = self.scene.sets[set_name]
            if arrays is None:
                arrays = {name: ps.arrays[name] for name in ps.ghosted}
            self.scene.exchange.update_grid(ps, arrays)

    def _frame(self, name: str, set_name: str, props) -> None:
        if self.parallel:
            from .mpi import write_frame

            write_frame(self, name, set_name, props)  # .vtu per rank + .pvtu, balance report
            return
        if self.out_dir is None:
            return
        w = self.writers.get(name)
        if w is None:
            w = self.writers[name] = FrameWriter(self.out_dir, name)
        w.write(self.scene.sets[set_name], list(props), self.step, self.time)

    def _row(self, name: str, values: dict) -> None:
        if self.parallel:
            from .mpi import settle_checks

            settle_checks(self)  # a deferred non-finite check stops the run before output
        self.last_row = dict(values)
        self.rows.setdefault(name, []).append((self.step, self.time, dict(values)))
        if self.out_dir is None or self.rank != 0:
            return
        s = self.series.get(name)
        if s is None:
            s = self.series[name] = CSVSeries(self.out_dir / f"{name}.csv", list(values),
                                              self.scene.domain.dim)
        s.append(self.step, self.time, values)

    @property
    def rows(self) -> dict:
        if not hasattr(self, "_rows"):
            self._rows = {}
        return self._rows

    # ---- the cycle
    def prime(self) -> None:
        """Generated when the first step needs work before step 0 (verlet forces)."""

    def check(self) -> None:
        if self.parallel:
            # mpi.check_finite_collective, bound by go_parallel (an import statement here
            # cost ~15 us a step on 2 ranks): a NaN on any rank stops every rank
            self._check_collective(self)
            return
        check_finite(list(self.scene.sets.values()), self.step, self.time, names=self.state)

    def step_once(self) -> None:
        # an overflow becomes inf/nan and is reported by check() with step, particle, property
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self.advance()
        self.step += 1
        self.time += self.dt
        self.check()
        self.observe()

    def run(self, steps: int | None = None, progress=None) -> None:
        if steps is None:
            steps = self.default_steps()
        if self.step == 0:
            self.prime()
            self.check()
            self.observe()
        for _ in range(int(steps)):
            self.step_once()
            if progress is not None:
                progress(self)
        if self.parallel:
            from .mpi import settle_checks

            settle_checks(self)  # the last step's non-finite check (deferred under MPI)

    def snapshot(self, path) -> Path | None:
        """A PNG of the first set that the timeloop integrates, coloured by its first state."""
        for set_name, props in (self.state or {}).items():
            ps = self.scene.sets[set_name]
            prop = next((p for p in props if p != "pos"), None) or next(iter(ps.props), None)
            if self.parallel:
                from .mpi import local_snapshot

                return local_snapshot(self, path, set_name, prop)  # this rank's part
            write_png(path, self.scene.sets[set_name], prop, self.scene.domain,
                      title=f"{self.name} {set_name} step {self.step}")
            return Path(path)
        return None


def _spec(v) -> tuple[str, int]:
    if isinstance(v, tuple):
        return v
    raise TypeError(f"buffer spec must be (set, components), got {v!r}")


def main(cls, argv=None) -> int:
    """``python generated.py --steps N --out DIR --param NAME=VALUE``: values in SI."""
    ap = argparse.ArgumentParser(prog=cls.name)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out", default=f"out/{cls.name}")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    params = {}
    for item in a.param:
        k, _, v = item.partition("=")
        params[k] = float(v)
    sim = cls(params, a.out, a.seed)
    t0 = _time.perf_counter()
    sim.run(a.steps)
    dt = _time.perf_counter() - t0
    print(f"{sim.step} steps in {dt:.2f} s", file=sys.stderr)
    return 0
