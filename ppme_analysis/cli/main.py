"""``ppme COMMAND ...``: one entry point for the ppme tools.

``ppme lint`` is ``ppme-lint``; ``ppme run``, ``ppme compile`` and ``ppme opt`` hand their
arguments to ``ppme_analysis.cli.run``, ``.compile`` and ``.opt``. Each command's module is
imported only when that command runs, so ``ppme lint`` starts as fast as ``ppme-lint``.
"""

from __future__ import annotations

import importlib
import inspect
import sys

from .. import __version__

COMMANDS = {
    "lint": ("ppme_analysis.cli.lint", "check programs: names, types, units, stability, liveness"),
    "run": ("ppme_analysis.cli.run", "run a simulation"),
    "compile": ("ppme_analysis.cli.compile", "write the generated Python/numba module"),
    "opt": ("ppme_analysis.cli.opt", "rewrite floating-point expressions for accuracy"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items())
    return (
        "usage: ppme [--version] COMMAND [ARGS...]\n\n"
        f"commands:\n{rows}\n\n"
        "`ppme COMMAND --help` describes a command."
    )


def _call(func, argv: list[str], prog: str):
    """Call a command's ``main`` with its arguments: as ``main(argv)`` when it takes them,
    else with ``sys.argv`` set (an argparse ``main()`` reads sys.argv[1:])."""
    try:
        params = inspect.signature(func).parameters
    except (TypeError, ValueError):
        params = {}
    if "prog" in params:
        return func(argv, prog=prog)
    if params:
        return func(argv)
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        return func()
    finally:
        sys.argv = saved


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"ppme {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"ppme: error: unknown command '{command}'\n\n{usage()}", file=sys.stderr)
        return 2
    module_name = COMMANDS[command][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name != module_name:
            raise
        print(f"ppme: error: `ppme {command}` is not available in this installation "
              f"({module_name} is missing)", file=sys.stderr)
        return 2
    main_func = getattr(module, "main", None)
    if main_func is None:
        print(f"ppme: error: {module_name} has no main()", file=sys.stderr)
        return 2
    try:
        rc = _call(main_func, rest, f"ppme {command}")
    except SystemExit as e:  # an argparse-based main may exit instead of returning
        rc = e.code
    if rc is None:
        return 0
    if isinstance(rc, int):
        return rc
    print(rc, file=sys.stderr)  # sys.exit("message") convention
    return 1


if __name__ == "__main__":
    sys.exit(main())
