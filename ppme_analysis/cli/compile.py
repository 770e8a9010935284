"""``ppme compile FILE -o out.py``: write the generated Python module with numba kernels."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .build import BuildError, check_and_generate, write_atomic


def main(argv=None, prog: str = "ppme compile") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("file", help="a .ppme program")
    ap.add_argument("-o", "--output", help="where to write the module (default: stdout)")
    ap.add_argument("--accuracy", action="store_true",
                    help="apply the accuracy rewrites of ppme-opt in the generated code")
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:
        return 2 if e.code else 0
    try:
        _, source = check_and_generate(a.file, accuracy=a.accuracy)
    except BuildError as e:
        print(e.text, file=sys.stderr)
        return e.code
    if a.output in (None, "-"):
        sys.stdout.write(source)
    else:
        write_atomic(Path(a.output), source)
        print(f"wrote {a.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
