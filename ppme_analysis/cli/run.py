"""``ppme run FILE``: check, generate, compile (cached) and run a simulation.

    ppme run examples/gray_scott.ppme --steps 200 --out runs/gs
    ppme run examples/dem_avalanche.ppme --param dt=5e-5s --steps 1000
    mpiexec -n 2 ppme run FILE        (or: ppme run FILE --ranks 2)

Writes VTK frames (``.vtu`` + ``.pvd``) and CSV observables under ``--out`` and a PNG
snapshot at the end; a non-finite value stops the run naming the step, particle and
property.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from .build import BuildError, check_and_generate, load_module

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


class UsageError(Exception):
    pass


def parse_param(item: str, ctx) -> tuple[str, float | tuple]:
    """``NAME=VALUE[unit]`` → (name, SI value), the unit checked against the param's."""
    name, eq, text = item.partition("=")
    name = name.strip()
    if not eq or not name:
        raise UsageError(f"--param {item!r}: write NAME=VALUE, e.g. dt=5e-5s")
    decls = {p.name: p for p in ctx.program.decls if type(p).__name__ == "Param"}
    if name not in decls:
        near = ", ".join(sorted(decls)) or "none"
        raise UsageError(f"--param {name}: the program has no param {name!r} (params: {near})")
    m = _NUMBER.match(text)
    if not m:
        raise UsageError(f"--param {item!r}: {text!r} is not a number with an optional unit")
    value = float(m.group(1))
    unit_text = m.group(2).strip()
    if unit_text.startswith("[") and unit_text.endswith("]"):
        unit_text = unit_text[1:-1].strip()
    want = (ctx.facts.get("units") or {}).get("params", {}).get(name)
    if unit_text:
        from ..unitdb import UnitError, parse_unit_text

        try:
            got = parse_unit_text(unit_text)
        except (UnitError, ValueError) as e:
            raise UsageError(f"--param {name}: unknown unit {unit_text!r} ({e})") from None
        if want is not None and not got.same_dimension(want):
            raise UsageError(f"--param {name}: {unit_text} is {got}, but {name} is {want}")
        value *= float(got.scale)
    elif want is not None and not want.dimensionless:
        # a bare number is in the param's declared unit, as in the program
        decl = decls[name]
        if decl.type is not None and decl.type.unit is not None:
            from ..scene import unit_factor

            value *= unit_factor(decl.type.unit)
    return name, value


def _launch_ranks(args, argv) -> int:
    exe = shutil.which("mpiexec") or shutil.which("mpirun")
    if exe is None:
        bindir = Path(sys.executable).parent
        for cand in ("mpiexec", "mpirun"):
            if (bindir / cand).exists():
                exe = str(bindir / cand)
                break
    if exe is None:
        print("ppme run: --ranks needs MPI: no mpiexec found. Install it with "
              "`pip install 'ppme[mpi]'` (mpich from PyPI) or your system's MPI.", file=sys.stderr)
        return 2
    rest = [a for a in argv]
    i = rest.index("--ranks") if "--ranks" in rest else None
    if i is not None:
        del rest[i:i + 2]
    else:
        rest = [a for a in rest if not a.startswith("--ranks=")]
    cmd = [exe, "-n", str(args.ranks), sys.executable, "-m", "ppme_analysis.cli.run", *rest]
    return subprocess.call(cmd)


def _mpi_comm():
    """The world communicator when started under mpiexec with more than one rank."""
    if not any(k in os.environ for k in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMI_SIZE",
                                          "OMPI_COMM_WORLD_SIZE", "PMIX_RANK")):
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        print("ppme run: started under mpiexec but mpi4py is missing: "
              "`pip install 'ppme[mpi]'`", file=sys.stderr)
        raise SystemExit(2)
    comm = MPI.COMM_WORLD
    return comm if comm.Get_size() > 1 else None


def main(argv=None, prog: str = "ppme run") -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog=prog, description="check, compile and run a .ppme scene")
    ap.add_argument("file")
    ap.add_argument("--steps", type=int, help="number of steps (default: the timeloop's)")
    ap.add_argument("--out", help="output folder (default: runs/NAME)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="override a param, with its unit: --param dt=5e-5s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--accuracy", action="store_true", help="use ppme-opt's accuracy rewrites")
    ap.add_argument("--ranks", type=int, default=None, help="run on N MPI ranks via mpiexec")
    ap.add_argument("--flush-subnormals", action="store_true",
                    help="opt-in, not IEEE: grid sweeps (one rank, x86-64) treat values below "
                         "2.2e-308 as 0 (FTZ|DAZ), which avoids slow subnormal arithmetic; "
                         "see docs/codegen.md")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--no-png", action="store_true")
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:
        return 2 if e.code else 0
    if a.ranks is not None and a.ranks > 1 and "PMI_RANK" not in os.environ:
        return _launch_ranks(a, argv)
    comm = _mpi_comm()
    rank = 0 if comm is None else comm.Get_rank()
    say = (lambda *x, **k: print(*x, **k)) if rank == 0 else (lambda *x, **k: None)
    try:
        ctx, source = check_and_generate(a.file, accuracy=a.accuracy)
        params = dict(parse_param(p, ctx) for p in a.param)
    except BuildError as e:
        say(e.text, file=sys.stderr)
        return e.code
    except UsageError as e:
        say(f"ppme run: {e}", file=sys.stderr)
        return 2
    mod = ctx.program.module
    name = mod.name if mod else Path(a.file).stem
    out = Path(a.out or os.path.join("runs", name))
    from ppme_runtime.checks import NonFiniteError
    from ppme_runtime.driver import SceneSetupError

    t0 = time.perf_counter()
    module = load_module(source, name)
    try:
        sim = module.Simulation(params, out, a.seed, comm=comm) if comm is not None else \
            module.Simulation(params, out, a.seed)
    except ImportError as e:
        say(f"ppme run: {a.file}: an extern function's module cannot be imported: {e} "
            "(put it on PYTHONPATH)", file=sys.stderr)
        return 1
    except (SceneSetupError, ValueError) as e:
        say(f"ppme run: {a.file}: cannot set up the scene: {e}", file=sys.stderr)
        return 1
    if a.flush_subnormals:
        from ppme_runtime import fpenv

        if not fpenv.SUPPORTED:
            say("ppme run: --flush-subnormals needs x86-64; the run stays IEEE", file=sys.stderr)
        sim.flush_subnormals = True
    steps = a.steps if a.steps is not None else sim.default_steps()
    setup = time.perf_counter() - t0
    n_particles = sum(ps.n_local for ps in sim.scene.sets.values() if not ps.immobile)
    if comm is not None:
        n_particles = comm.allreduce(n_particles)  # every rank's own particles
    say(f"{name}: {n_particles} particles, {steps} steps of dt = {sim.dt:g} "
        f"(set up in {setup:.1f} s)", file=sys.stderr)
    # numba compiles a kernel at its first call (or loads it from its cache), so step 1
    # carries the compilation: it is timed apart, and the rate is that of the later steps
    first_done: list[float] = []

    def note_first_step(s) -> None:
        if not first_done:
            first_done.append(time.perf_counter())

    t1 = time.perf_counter()
    try:
        if a.no_progress or rank != 0 or not sys.stderr.isatty() and os.environ.get("CI"):
            sim.run(steps, progress=note_first_step)
        else:
            _run_with_progress(sim, steps, note_first_step)
    except NonFiniteError as e:
        say(f"ppme run: {a.file}: {e}", file=sys.stderr)
        return 1
    t2 = time.perf_counter()
    wall = t2 - t1
    first = (first_done[0] - t1) if first_done else 0.0
    timed_steps, timed_wall = (steps - 1, t2 - first_done[0]) if steps > 1 and first_done else (steps, wall)
    rate = n_particles * timed_steps / timed_wall if timed_wall > 0 else math.inf
    removed = {k: ps.removed if comm is None else comm.allreduce(ps.removed)
               for k, ps in sim.scene.sets.items()}
    removed = {k: v for k, v in removed.items() if v}
    later = (f" (step 1, which compiles or loads the kernels: {first:.2f} s; steps 2-{steps}:"
             if timed_steps < steps else ":")
    say(f"{steps} steps in {wall:.2f} s{later} {timed_steps / max(timed_wall, 1e-9):.1f} steps/s, "
        f"{rate:.3g} particle-steps/s" + (")" if timed_steps < steps else "")
        + (f"; removed at open sides: {removed}" if removed else ""), file=sys.stderr)
    if not a.no_png:
        png = sim.snapshot(out / f"{name}.png")  # collective under MPI (gathers to rank 0)
        if png is not None:
            say(f"wrote {out}/ (VTK frames, CSV observables, {png.name})", file=sys.stderr)
    return 0


def _run_with_progress(sim, steps: int, after_step=None) -> None:
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeRemainingColumn)

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[rate]} steps/s"), TimeRemainingColumn(),
                  transient=False) as bar:
        task = bar.add_task(sim.name, total=steps, rate="-")
        t0 = time.perf_counter()
        last = [t0]

        def tick(s):
            if after_step is not None:
                after_step(s)
            now = time.perf_counter()
            if now - last[0] > 0.2 or s.step >= steps:
                done = bar.tasks[0].completed + 1
                bar.update(task, completed=done,
                           rate=f"{done / max(now - t0, 1e-9):.1f}")
                last[0] = now
            else:
                bar.advance(task)

        sim.run(steps, progress=tick)


if __name__ == "__main__":
    sys.exit(main())
