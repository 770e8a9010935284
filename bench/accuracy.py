"""The Hamming NMSE benchmark of the accuracy rewriter (FPBench's 28 problems).

    python bench/accuracy.py                 # the 28 Hamming problems
    python bench/accuracy.py --only quad     # names containing "quad"
    python bench/accuracy.py --measure       # also numba ns/evaluation before and after
    python bench/accuracy.py --rest          # then the rest of FPBench, as a broader report
    python bench/accuracy.py --scenes        # speed-for-accuracy table of examples/*.ppme

Per benchmark: mean bits of error of the original, of our rewrite and of the benchmark's
best `:alt` target, all on the same fresh test points (1024, uniform over the bit
patterns allowed by the precondition, never used for the search), and the seconds taken;
then the means and the median time. The machine's load average is printed too: the
figures are wall-clock seconds on a shared 2-core machine, and the process's CPU seconds
(what the run takes on an idle machine; the search's own budget is in CPU seconds, so its
result does not depend on the load).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ppme_analysis.passes.accuracy import expr as ex  # noqa: E402
from ppme_analysis.passes.accuracy.errors import bits  # noqa: E402
from ppme_analysis.passes.accuracy.search import Search, measure_front  # noqa: E402

# FPBench data: $FPBENCH, else shared/ beside the checkout
FPBENCH = Path(os.environ.get("FPBENCH") or Path(__file__).resolve().parents[2] / "shared" / "fpbench")
HAMMING = FPBENCH / "herbie" / "bench" / "hamming"


def cores_of(files):
    out = []
    for f in files:
        try:
            for c in ex.read_fpcore(Path(f).read_text(encoding="utf-8")):
                out.append((Path(f).name, c))
        except ex.ExprError as exc:
            print(f"# {f}: skipped ({exc})", file=sys.stderr)
    return out


def run_one(core, args):
    t = time.perf_counter()
    s = Search(core.body, core.pre, seed=args.seed, n_train=args.samples, n_test=args.test,
               time_budget=args.time)
    r = s.run()
    secs = time.perf_counter() - t
    target = None
    for alt in core.alts:
        if not set(ex.free_vars(alt)) <= set(core.args):
            continue
        err = float(bits(s.test.values(alt), s.test.truth).mean()) if len(s.test) else None
        if err is not None and (target is None or err < target):
            target = err
    if args.measure:
        measure_front(r, s.test.columns)
    return r, target, secs


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", action="append", default=[])
    p.add_argument("--measure", action="store_true")
    p.add_argument("--rest", action="store_true")
    p.add_argument("--no-hamming", action="store_true", help="with --rest: only the rest")
    p.add_argument("--rest-limit", type=int, default=0,
                   help="--rest: at most this many cores (0: all), spread over the files")
    p.add_argument("--scenes", action="store_true", help="only the speed-for-accuracy table")
    p.add_argument("--threshold", type=float, default=0.25,
                   help="--scenes: report expressions losing more bits than this")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--test", type=int, default=1024)
    p.add_argument("--time", type=float, default=8.0)
    args = p.parse_args(argv)

    print(f"# load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    if args.scenes:
        return scenes(args)
    cores = cores_of(sorted(glob.glob(str(HAMMING / "*.fpcore"))))
    if args.only:
        cores = [(f, c) for f, c in cores if any(o in c.name for o in args.only)]
    if args.no_hamming:
        cores = []
    rows = []
    hdr = (f"{'benchmark':34s} {'orig':>7s} {'ours':>7s} {'target':>7s} {'secs':>6s} "
           f"{'cpu s':>6s}")
    if args.measure:
        hdr += f" {'ns before':>9s} {'ns after':>9s}"
    print(hdr)
    for fname, core in cores:
        r, target, secs = run_one(core, args)
        row = {"file": fname, "name": core.name, "bits_before": r.bits_before,
               "bits_after": r.bits_after, "target": target, "seconds": secs,
               "cpu_seconds": r.cpu_seconds,
               "rewritten": ex.to_source(r.best), "ns_before": r.ns_before,
               "ns_after": r.ns_after}
        rows.append(row)
        line = (f"{core.name[:34]:34s} {r.bits_before:7.2f} {r.bits_after:7.2f} "
                f"{target if target is not None else float('nan'):7.2f} {secs:6.1f} "
                f"{r.cpu_seconds:6.1f}")
        if args.measure:
            line += f" {r.ns_before:9.1f} {r.ns_after:9.1f}"
        print(line, flush=True)
    if rows:
        mean = lambda k: statistics.mean(r[k] for r in rows)
        tg = [r["target"] for r in rows if r["target"] is not None]
        print(f"{'mean':34s} {mean('bits_before'):7.2f} {mean('bits_after'):7.2f} "
              f"{statistics.mean(tg) if tg else float('nan'):7.2f} {mean('seconds'):6.1f} "
              f"{mean('cpu_seconds'):6.1f}")
        print(f"median seconds per benchmark: wall "
              f"{statistics.median(r['seconds'] for r in rows):.1f}, CPU "
              f"{statistics.median(r['cpu_seconds'] for r in rows):.1f}")
        worse = [r["name"] for r in rows if r["bits_after"] > r["bits_before"] + 1e-9]
        print(f"worse than the original: {worse or 'none'}")
        print(f"(targets: mean over the {len(tg)} benchmarks with a usable :alt)")
    print(f"# load average at end: {os.getloadavg()[0]:.2f}")
    if args.rest:
        rest = [f for f in sorted(glob.glob(str(FPBENCH / "**" / "*.fpcore"), recursive=True))
                if "hamming" not in f]
        print(f"\n# the rest of FPBench: {len(rest)} files")
        others = [(f, c) for f, c in cores_of(rest) if c.precision in ("binary64", "real")]
        if args.rest_limit and len(others) > args.rest_limit:
            step = len(others) / args.rest_limit
            others = [others[int(i * step)] for i in range(args.rest_limit)]
        done = []
        for fname, core in others:
            if core.precision not in ("binary64", "real"):
                continue
            try:
                r, target, secs = run_one(core, args)
            except Exception as exc:  # a benchmark we cannot model is reported, not fatal
                print(f"{core.name[:34]:34s} skipped: {exc}")
                continue
            print(f"{core.name[:34]:34s} {r.bits_before:7.2f} {r.bits_after:7.2f} "
                  f"{target if target is not None else float('nan'):7.2f} {secs:6.1f} "
                  f"{r.cpu_seconds:6.1f}", flush=True)
            done.append((r.bits_before, r.bits_after, secs))
        if done:
            print(f"{'mean over ' + str(len(done)):34s} "
                  f"{statistics.mean(d[0] for d in done):7.2f} "
                  f"{statistics.mean(d[1] for d in done):7.2f}         "
                  f"{statistics.mean(d[2] for d in done):6.1f}")
            print(f"worse than the original: {sum(d[1] > d[0] + 1e-9 for d in done)}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


DEMO = Path(__file__).resolve().parent.parent / "examples" / "bad" / "A001_cancellation.ppme"


def scenes(args):
    """Each example scene's expressions that lose more than ``--threshold`` bits over the
    scene's inputs: numba ns/evaluation and bits, before and after the rewrite."""
    from ppme_analysis.passes.accuracy.program import find_rewrites

    root = Path(__file__).resolve().parent.parent
    files = [(str(p.relative_to(root)), p.read_bytes()) for p in sorted(root.glob("examples/*.ppme"))]
    files.append(("(demo) examples/bad/A001_cancellation.ppme", DEMO.read_bytes()))
    print(f"{'scene':22s} {'line':>4s} {'bits':>13s} {'ns/eval':>15s}  expression -> rewrite")
    for name, data in files:
        t = time.perf_counter()
        rep = find_rewrites(data, name, threshold=args.threshold,
                            options=dict(n_train=args.samples, n_test=args.test,
                                         time_budget=args.time), measure=True)
        if not rep.rewrites:
            print(f"{name:22s}    -  none above {args.threshold} bits "
                  f"({time.perf_counter() - t:.1f} s)")
        for r in rep.rewrites:
            print(f"{name:22s} {r.line:4d} {r.bits_before:5.2f} -> {r.bits_after:5.2f} "
                  f"{r.ns_before:6.1f} -> {r.ns_after:6.1f}  {r.original} -> {r.rewritten}")
    print(f"# load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
