"""``ppme-opt``: the Herbie-style accuracy rewriter on the command line.

  ppme-opt --expr "sqrt(x + 1) - sqrt(x)" --pre "1 <= x <= 1e16" [--json]
  ppme-opt --fpcore FILE.fpcore [--json]
  ppme-opt --accuracy FILE.ppme [--write] [--budget 1.5] [--threshold 2] [--json]

Exit status: 0 done (nothing to improve is fine), 1 ``--accuracy --check`` found
expressions to rewrite, 2 bad input (a message with a code and a position).
The engine (``ppme_analysis.passes.accuracy``) is imported only when used.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

PROG = "ppme-opt"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Rewrite floating-point expressions "
                                "to lose fewer bits (Herbie's method), and say what it costs.")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--expr", help="one expression in Python-operator syntax")
    mode.add_argument("--fpcore", metavar="FILE", help="an FPBench file: one result per core")
    mode.add_argument("--accuracy", metavar="FILE.ppme",
                      help="rewrite the scalar expressions of a ppme program")
    p.add_argument("--pre", help='precondition, e.g. "1 <= x <= 1e16" (default: every double)')
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--samples", type=int, default=256, help="training points (default 256)")
    p.add_argument("--test-samples", type=int, default=1024, help="points for the figures")
    p.add_argument("--time", type=float, default=8.0, help="search budget per expression, "
                   "CPU seconds, sampling not included (default 8)")
    p.add_argument("--no-measure", action="store_true",
                   help="skip the numba-measured cost (ns per evaluation)")
    p.add_argument("--write", action="store_true", help="--accuracy: rewrite the file")
    p.add_argument("--budget", type=float, default=None,
                   help="--accuracy: largest allowed cost growth factor, e.g. 1.5")
    p.add_argument("--threshold", type=float, default=2.0,
                   help="--accuracy: report expressions losing more bits than this (default 2)")
    return p


def _fail(where: str, message: str) -> int:
    print(f"{where}: A002 {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.expr is not None:
        return _run_expr(args)
    if args.fpcore is not None:
        return _run_fpcore(args)
    return _run_ppme(args)


def _options(args) -> dict:
    return dict(seed=args.seed, n_train=args.samples, n_test=args.test_samples,
                time_budget=args.time)


def _run_expr(args) -> int:
    from ..passes.accuracy import expr as ex
    from ..passes.accuracy.search import improve, measure_front

    try:
        e = ex.parse(args.expr)
    except ex.ExprError as exc:
        return _fail(f"--expr:1:{exc.col}", f"bad expression: {exc}")
    pre = None
    if args.pre:
        try:
            pre = ex.parse(args.pre)
        except ex.ExprError as exc:
            return _fail(f"--pre:1:{exc.col}", f"bad precondition: {exc}")
        extra = set(ex.free_vars(pre)) - set(ex.free_vars(e))
        if extra:
            return _fail("--pre:1:1", f"precondition names unknown variables {sorted(extra)}")
    try:
        result = improve(e, pre, **_options(args))
    except ValueError as exc:
        return _fail("--pre:1:1", str(exc))
    if not args.no_measure:
        measure_front(result)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(render(result))
    return 0


def _run_fpcore(args) -> int:
    from ..passes.accuracy import expr as ex
    from ..passes.accuracy.search import improve, measure_front

    try:
        with open(args.fpcore, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        return _fail(f"{args.fpcore}:1:1", f"cannot read: {exc.strerror}")
    try:
        cores = ex.read_fpcore(text)
    except ex.ExprError as exc:
        return _fail(f"{args.fpcore}:1:1", f"bad FPCore: {exc}")
    out = []
    for core in cores:
        entry = {"name": core.name, "line": core.line}
        if core.precision not in ("binary64", "real"):
            entry["error"] = f"precision {core.precision} is not supported (binary64 only)"
            out.append(entry)
            continue
        result = improve(core.body, core.pre, **_options(args))
        if not args.no_measure:
            measure_front(result)
        entry |= result.to_json()
        out.append(entry)
        if not args.json:
            print(f"== {core.name or '(unnamed)'} (line {core.line})")
            print(render(result))
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


def render(result) -> str:
    from ..passes.accuracy.expr import to_source

    d = result.to_json()
    ns = lambda k: f", {d[k]:.1f} ns" if k in d else ""
    lines = [
        f"optimized for {d['optimized_for']} ({d['samples']['train']} training, "
        f"{d['samples']['test']} test points, {d['samples']['dropped_invalid']} points "
        "without a real value dropped); outside this range the rewrite is not checked",
        f"original:  {d['expr']}",
        f"           {d['bits_before']:.2f} bits (max {d['max_bits_before']:.1f}), "
        f"cost {d['cost_before']:g}{ns('ns_before')}",
        f"rewritten: {d['rewritten']}",
        f"           {d['bits_after']:.2f} bits (max {d['max_bits_after']:.1f}), "
        f"cost {d['cost_after']:g}{ns('ns_after')}",
        "front (bits, cost, expression):",
    ]
    for a in d["front"]:
        extra = f" {a['ns']:.1f} ns" if "ns" in a else ""
        lines.append(f"  {a['bits']:7.2f}  {a['cost']:6g}{extra}  {a['expr']}")
    for n in d.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)


def _run_ppme(args) -> int:
    from ..passes.accuracy.program import find_rewrites

    path = args.accuracy
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        return _fail(f"{path}:1:1", f"cannot read: {exc.strerror}")
    report = find_rewrites(data, path, threshold=args.threshold, budget=args.budget,
                           options=_options(args), measure=not args.no_measure)
    for d in report.problems:
        print(f"{path}:{d['line']}:{d['column']}: {d['code']} {d['message']}", file=sys.stderr)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        for r in report.rewrites:
            print(f"{path}:{r.line}:{r.col}: {r.original} -> {r.rewritten}\n"
                  f"    bits {r.bits_before:.2f} -> {r.bits_after:.2f}, cost "
                  f"{r.cost_before:g} -> {r.cost_after:g}"
                  + (f", {r.ns_before:.1f} -> {r.ns_after:.1f} ns" if r.ns_before else "")
                  + f"  (over {r.ranges})")
        if not report.rewrites:
            print(f"{path}: no expression loses more than {args.threshold:g} bits "
                  "over the scene's inputs")
        if report.rewrites and not args.write:
            sys.stdout.write(report.diff())
    if args.write and report.rewrites:
        write_atomically(path, report.new_text())
    return 0


def write_atomically(path: str, text: str) -> None:
    """Write through a temporary file in the same directory and rename it over ``path``,
    so a crash never leaves a half-written program."""
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".ppme-opt-", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        try:
            os.chmod(tmp, os.stat(path).st_mode & 0o7777)
        except OSError:
            pass
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
