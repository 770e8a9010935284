"""``ppme-lint PATH...``: check ppme programs, ruff style.

Exit status: 0 no findings, 1 findings (errors or warnings; info findings never fail a
run), 2 a usage or configuration error or a path that does not exist.

The linter never executes or imports the user's program: it runs the one pipeline
(``pipeline.check``) up to ``STOP_LINT``, and up to the accuracy pass only when an ``A``
code is selected explicitly. It must start fast (it runs in pre-commit on every commit),
so this module imports only what linting needs; output formats, difflib, tomllib and the
accuracy engine are imported when used.

Library use (``ppme-lsp`` shares this): ``settings_for(path)`` and ``lint_source(data,
path, settings)`` give the findings ``ppme-lint`` would report for one file.
"""

from __future__ import annotations

import argparse
import os
import sys

from .. import __version__
from ..config import (
    DEFAULT_EXCLUDE,
    ConfigError,
    ConfigResolver,
    Layer,
    inline_directives,
    inline_layer,
    LintConfig,
    RuleSelection,
    is_excluded,
    load_config_file,
    per_file_ignores,
    split_codes,
    validate_selectors,
)
from ..diagnostics import ERROR, INFO, Diagnostic, Rule
from ..ir import Span

PROG = "ppme-lint"
MAX_FIX_ROUNDS = 10  # re-lint and fix again while fixes apply (colliding fixes wait a round)


class InternalError(Rule):
    code = "P900"
    name = "internal-error"
    severity = ERROR
    template = "internal error in {where}: {error} (a bug in ppme, not in this program; please report it)"
    doc = """
    A pass of ppme failed with an unexpected exception on this file.

    This is a bug in ppme, not in the program being checked. The linter reports it as a
    finding of the file instead of crashing, skips the failing pass and still runs the
    others, so the remaining findings are reported too. Please report the message and the
    file to the ppme developers.

    There is no bad example: no correct ppme program should trigger it.
    """


# The position an internal error is reported at (the file's start: there is no better one).
FILE_START = Span(1, 1, 1, 1)


# ------------------------------------------------------------------ settings


class Settings:
    """Everything that decides what ``ppme-lint`` reports for one file."""

    __slots__ = ("config", "selection", "cli", "show_info")

    def __init__(self, config: LintConfig, selection: RuleSelection, cli: Layer | None = None,
                 show_info: bool = False):
        self.config = config
        self.selection = selection
        self.cli = cli  # kept to rebuild the selection with a file's own directives
        self.show_info = show_info

    @property
    def runs_accuracy(self) -> bool:
        return "accuracy" in self.extra_passes()

    def extra_passes(self) -> list[str]:
        """The passes after lint's last (``STOP_LINT``) that must run because a code they
        report is selected explicitly (``--extend-select A`` runs the accuracy pass,
        ``G001`` the code generator), in pipeline order."""
        selectors = self.selection.explicit_selectors()
        if not selectors:
            return []
        from .. import diagnostics, passes, pipeline

        order = passes.PIPELINE
        first_extra = order.index(pipeline.STOP_LINT) + 1 if pipeline.STOP_LINT in order else len(order)
        later = set(order[first_extra:])
        if not any(s[0] not in LINT_FAMILIES for s in selectors):
            return []  # the common case: only families of lint's own passes
        diagnostics.all_rules()  # the later passes' rules, to know which pass reports what
        needed = set()
        for code, rule in list(diagnostics.RULES.items()):
            stage = rule_pass(rule)
            if stage in later and any(code.startswith(s) for s in selectors):
                needed.add(stage)
        return [name for name in order if name in needed]


# The families that the passes up to STOP_LINT report: selecting them never runs more.
LINT_FAMILIES = frozenset("PNTUOSL")


def rule_pass(rule) -> str | None:
    """The pass that reports a rule: rules are defined in their pass's module."""
    parts = rule.__module__.split(".")
    if len(parts) >= 3 and parts[0] == "ppme_analysis" and parts[1] == "passes":
        return parts[2]
    return None


def settings_for(
    path: str,
    config: LintConfig | None = None,
    cli: Layer | None = None,
    show_info: bool = False,
    resolver: ConfigResolver | None = None,
    inline: Layer | None = None,
) -> Settings:
    """The settings of one file: its pyproject.toml's [tool.ppme.lint], then the file's own
    ``# ppme-lint:`` directives (``inline``), then the command line's selectors (``cli``),
    then the config's per-file ignores for this path."""
    if config is None:
        config = (resolver or ConfigResolver()).for_path(path)
    layers = [Layer(tuple(config.select) if config.select is not None else None,
                    tuple(config.extend_select), tuple(config.ignore))]
    if inline is not None:
        layers.append(inline)
    if cli is not None:
        layers.append(cli)
    pfi = per_file_ignores(path, config) if path not in ("-", "") else []
    if pfi:
        layers.append(Layer(ignore=tuple(pfi)))
    return Settings(config, RuleSelection(layers, show_info=show_info or config.show_info), cli, show_info)


def with_file_directives(settings: Settings, text: str, path: str) -> Settings:
    """The settings once the file's ``# ppme-lint: extend-select = ...`` lines are added
    (between the configuration and the command line). Bad directives are usage errors."""
    try:
        directives = inline_directives(text)
    except ConfigError as e:
        raise ConfigError(f"{path}:{e}") from None
    layer = inline_layer(directives)
    if layer is None:
        return settings
    for d in directives:
        validate(d.codes, f"{path}:{d.line}")
    return settings_for(path, settings.config, settings.cli, settings.show_info, inline=layer)


# ------------------------------------------------------------------ linting one file


class LintResult:
    """One file's outcome: what is reported, what ``# noqa`` silenced, the decoded text
    the spans refer to, and the pipeline's Context (None if it could not start)."""

    __slots__ = ("path", "diagnostics", "silenced", "source", "ctx")

    def __init__(self, path: str, diagnostics=None, silenced=None, source: str = "", ctx=None):
        self.path = path
        self.diagnostics: list[Diagnostic] = list(diagnostics or ())
        self.silenced: list[Diagnostic] = list(silenced or ())
        self.source = source
        self.ctx = ctx

    def __repr__(self) -> str:
        return f"LintResult({self.path!r}, {len(self.diagnostics)} findings, {len(self.silenced)} silenced)"


def _failing_pass(exc: BaseException) -> str | None:
    """Which pass raised: the ``name`` local of ``passes.run``'s frame in the traceback."""
    tb = exc.__traceback__
    found = None
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_name == "run" and frame.f_globals.get("__name__") == "ppme_analysis.passes":
            found = frame.f_locals.get("name")
        tb = tb.tb_next
    return found


def check_safely(data, path: str, config: dict, stop_after: str, skip: tuple[str, ...] = ()):
    """``pipeline.check`` that never raises: a pass that fails is reported as P900 and
    skipped, and the pipeline is run again without it, so the other passes still report."""
    from .. import pipeline

    skip = tuple(skip)
    internal: list[Diagnostic] = []
    ctx = None
    for _ in range(16):
        try:
            ctx = pipeline.check(data, path, config, stop_after=stop_after, skip=skip)
            break
        except Exception as e:  # noqa: BLE001 - the point is to survive any bug in a pass
            where = _failing_pass(e)
            error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            if len(error) > 300:
                error = error[:297] + "..."
            internal.append(
                InternalError(FILE_START, where=f"pass '{where}'" if where else "the pipeline", error=error)
            )
            if where is None or where in skip:
                break
            skip += (where,)
    if ctx is not None:
        for d in internal:
            ctx.report(d)
        ctx.diagnostics.sort(key=Diagnostic.sort_key)
        return ctx, ctx.source, ctx.diagnostics
    text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
    return None, text, internal


def _pipeline_index(name: str) -> int:
    from .. import passes

    return passes.PIPELINE.index(name) if name in passes.PIPELINE else len(passes.PIPELINE)


def lint_source(
    data: bytes | str, path: str = "-", settings: Settings | None = None, stop_after: str | None = None
) -> LintResult:
    """The findings ``ppme-lint`` reports for one file's contents (selected, not noqa'd).

    A pass after lint's usual last one runs when one of its codes is selected explicitly
    (an A code: the accuracy pass; a G code: the code generator); ``stop_after`` runs that
    pass too, without selecting anything."""
    from .. import noqa, pipeline

    if settings is None:
        settings = settings_for(path)
    if isinstance(data, bytes):
        head = data.decode("utf-8", "replace") if b"ppme-lint:" in data else ""
    else:
        head = data
    settings = with_file_directives(settings, head, path)
    stop, skip = pipeline.STOP_LINT, ()
    extra = settings.extra_passes()
    if stop_after is not None:
        extra = sorted(set(extra) | {stop_after}, key=_pipeline_index)
    if extra:
        # Run up to the furthest pass needed, skipping the later passes nobody asked for
        # (the code generator does not need the accuracy pass's sampling).
        from .. import passes

        stop = extra[-1]
        order = passes.PIPELINE
        start = order.index(pipeline.STOP_LINT) + 1
        skip = tuple(n for n in order[start: order.index(stop) + 1] if n not in extra)
    ctx, text, found = check_safely(data, path, dict(settings.config.tool), stop, skip)
    selected = [d for d in found if settings.selection.enabled(d.code, d.severity)]
    kept, silenced = noqa.split(selected, text)
    kept.sort(key=Diagnostic.sort_key)
    return LintResult(path, kept, silenced, text, ctx)


def failing(diagnostics) -> list[Diagnostic]:
    return [d for d in diagnostics if d.severity != INFO]


# ------------------------------------------------------------------ fixing


def _strict_text(data: bytes | str) -> tuple[str, bool] | None:
    """The file's text and whether it had a BOM; None when it is not valid UTF-8 (fixing
    it would write the replacement characters back)."""
    if isinstance(data, str):
        text = data
    else:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            return None
    if text.startswith("\ufeff"):
        return text[1:], True
    return text, False


def fix_source(data: bytes | str, path: str, settings: Settings) -> tuple[LintResult, str | None, int, bool]:
    """Apply safe fixes until none applies. Returns the final result, the fixed text (None
    if nothing changed), how many findings were fixed, and whether the file had a BOM."""
    from ..fixes import apply_fixes

    result = lint_source(data, path, settings)
    decoded = _strict_text(data)
    if decoded is None:
        return result, None, 0, False
    text, bom = decoded
    original, fixed_count = text, 0
    seen = {text}
    for _ in range(MAX_FIX_ROUNDS):
        # Spans refer to the pipeline's text; fix only when that is this text (up to CRLF).
        if result.source not in (text, text.replace("\r\n", "\n")):
            break
        new, fixed = apply_fixes(text, result.diagnostics)
        if not fixed or new in seen:  # nothing to do, or fixes that undo each other
            break
        seen.add(new)
        text, fixed_count = new, fixed_count + len(fixed)
        result = lint_source(text, path, settings)
    return result, (text if text != original else None), fixed_count, bom


# ------------------------------------------------------------------ finding files


def _walk(top: str, resolver: ConfigResolver):
    for root, dirs, files in os.walk(top):
        cfg = resolver.for_path(root)
        dirs[:] = sorted(
            d for d in dirs
            if d not in DEFAULT_EXCLUDE and not is_excluded(os.path.join(root, d), cfg)
        )
        for f in sorted(files):
            if f.endswith(".ppme"):
                p = os.path.normpath(os.path.join(root, f))  # "./a.ppme" is shown as "a.ppme"
                if not is_excluded(p, cfg):
                    yield p


def collect_files(paths, resolver: ConfigResolver) -> tuple[list[str], list[str]]:
    """(files to lint in order, paths that do not exist). Folders are searched for
    ``*.ppme``; files named explicitly are linted whatever their suffix, unless excluded
    (pre-commit passes every file explicitly, so ``exclude`` must apply to them too)."""
    files, missing, seen = [], [], set()
    for p in paths:
        if p == "-":
            candidates = ["-"]
        elif os.path.isdir(p):
            candidates = list(_walk(p, resolver))
        elif os.path.exists(p):
            candidates = [] if is_excluded(p, resolver.for_path(p)) else [p]
        else:
            missing.append(p)
            continue
        for c in candidates:
            key = c if c == "-" else os.path.realpath(c)
            if key not in seen:
                seen.add(key)
                files.append(c)
    return files, missing


# ------------------------------------------------------------------ command line


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog,
        description="Check ppme particle programs: names, types, units, redundant operators, "
        "stability, liveness (and floating-point accuracy when an A code is selected).",
        epilog="Exit status: 0 no findings, 1 errors or warnings (info findings never fail a run), "
        "2 usage or configuration error or a missing path. "
        "Settings come from [tool.ppme.lint] in the nearest pyproject.toml and from a file's own "
        "comment lines '# ppme-lint: extend-select|select|ignore = CODES'; '# noqa: CODE' "
        "silences one line.",
    )
    ap.add_argument("paths", nargs="*", metavar="PATH", help="files or folders (searched for *.ppme); '-' reads standard input")
    ap.add_argument("--output-format", choices=("text", "json", "sarif", "github"), default="text",
                    help="how findings are printed (default: text, 'path:line:col: CODE message')")
    ap.add_argument("--select", action="append", metavar="CODES", help="comma-separated code prefixes to report (replaces the configured selection); e.g. U,T001")
    ap.add_argument("--extend-select", action="append", metavar="CODES", help="code prefixes to report in addition")
    ap.add_argument("--ignore", action="append", metavar="CODES", help="code prefixes not to report")
    ap.add_argument("--statistics", action="store_true", help="print the number of findings per code instead of the findings")
    ap.add_argument("--exit-zero", action="store_true", help="exit 0 even when there are findings")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--fix", action="store_true", help="apply the safe fixes in place, then report what remains")
    mode.add_argument("--diff", action="store_true", help="print the diff the safe fixes would make and change nothing (exit 1 if there would be changes)")
    ap.add_argument("--show-info", action="store_true", help="also report info-severity findings")
    ap.add_argument("--explain-scene", metavar="FILE", help="print what the scene needs: properties allocated, ghosted, dropped; derived fields; hoisted invariants")
    ap.add_argument("--stdin-filename", metavar="NAME", help="the name to report for standard input (and to find its configuration)")
    ap.add_argument("--config", metavar="FILE", help="read [tool.ppme.lint] from this file instead of the nearest pyproject.toml")
    ap.add_argument("-q", "--quiet", action="store_true", help="print the findings only, no summary")
    ap.add_argument("--version", action="version", version=f"{prog} {__version__}")
    return ap


def _known_codes(full: bool) -> set[str]:
    from .. import diagnostics, passes, pipeline

    if full:
        try:
            diagnostics.all_rules()
        except Exception:  # noqa: BLE001 - a broken pass must not turn into a usage error
            pass
    else:
        for name in passes.PIPELINE:
            try:
                passes.get_pass(name)
            except Exception:  # noqa: BLE001 - reported as P900 when linting
                pass
            if name == pipeline.STOP_LINT:
                break
    return set(diagnostics.RULES)


def validate(selectors: list[str], where: str) -> None:
    """Unknown selectors are usage errors. The lint passes' rules are checked first; the
    accuracy engine (slow to import) only when a selector is not found among them."""
    bad = [s for s in selectors if s.upper() != s]
    if bad:
        raise ConfigError(f"{where}: rule selectors are upper case: {', '.join(bad)}")
    unknown = validate_selectors(selectors, _known_codes(full=False))
    if unknown:
        unknown = validate_selectors(unknown, _known_codes(full=True))
    if unknown:
        raise ConfigError(f"{where}: unknown rule selector{'s' if len(unknown) > 1 else ''}: {', '.join(unknown)}")


def _config_selectors(cfg: LintConfig) -> list[str]:
    out = list(cfg.select or ()) + list(cfg.extend_select) + list(cfg.ignore)
    for codes in cfg.per_file_ignores.values():
        out += codes
    return out


class _Run:
    """One invocation: resolves settings per file and keeps the findings."""

    def __init__(self, args):
        self.args = args
        fixed = load_config_file(args.config) if args.config else None
        self.resolver = ConfigResolver(fixed)
        self.cli = None
        if args.select is not None or args.extend_select or args.ignore:
            select = split_codes(args.select) if args.select is not None else None
            self.cli = Layer(
                tuple(select) if select is not None else None,
                tuple(split_codes(args.extend_select)),
                tuple(split_codes(args.ignore)),
            )
            validate(list(select or ()) + list(self.cli.extend_select) + list(self.cli.ignore), "command line")
        self._validated: set[int] = set()

    def settings(self, path: str) -> Settings:
        where = self.args.stdin_filename or os.getcwd() if path == "-" else path
        cfg = self.resolver.for_path(where)
        if id(cfg) not in self._validated:
            self._validated.add(id(cfg))
            selectors = _config_selectors(cfg)
            if selectors:
                validate(selectors, str(cfg.source or "configuration"))
        shown = self.args.stdin_filename if (path == "-" and self.args.stdin_filename) else path
        return settings_for(shown, cfg, self.cli, self.args.show_info)


def _read(path: str) -> bytes:
    if path == "-":
        return sys.stdin.buffer.read()
    with open(path, "rb") as fh:
        return fh.read()


def _encode(text: str, bom: bool) -> bytes:
    return (("\ufeff" if bom else "") + text).encode("utf-8")


def _explain(args) -> int:
    path = args.explain_scene
    if not os.path.isfile(path):
        print(f"{PROG}: error: no such file: {path}", file=sys.stderr)
        return 2
    try:
        from .. import scene_report
    except ModuleNotFoundError as e:
        if e.name not in ("ppme_analysis.scene_report",):
            raise
        print(f"{PROG}: error: --explain-scene needs ppme_analysis.scene_report, which is not "
              "part of this installation yet", file=sys.stderr)
        return 2
    from .. import pipeline

    run = _Run(args)
    settings = run.settings(path)
    ctx, _, found = check_safely(_read(path), path, dict(settings.config.tool), pipeline.STOP_LINT)
    if ctx is None:
        for d in found:
            print(f"{path}:1:1: {d.code} {d.message}", file=sys.stderr)
        return 1
    print(str(scene_report.explain(ctx)).rstrip("\n"))
    return 0


def _summary(reports, fixed: int | None) -> str:
    findings = sum(len(r.diagnostics) for r in reports)
    if findings == 0 and not fixed:
        return "All checks passed!"
    lines = []
    if fixed is not None:
        lines.append(f"Found {findings + fixed} finding{'s' if findings + fixed != 1 else ''} "
                     f"({fixed} fixed, {findings} remaining).")
    else:
        from ..fixes import safe_fix

        n_fixable = sum(1 for r in reports for d in r.diagnostics if safe_fix(d))
        lines.append(f"Found {findings} finding{'s' if findings != 1 else ''}.")
        if n_fixable:
            lines.append(f"[*] {n_fixable} fixable with `{PROG} --fix`.")
    return "\n".join(lines)


def run(argv=None, prog: str = PROG) -> int:
    args = build_parser(prog).parse_args(argv)
    if args.explain_scene:
        if args.paths:
            build_parser(prog).error("--explain-scene takes one FILE and no other paths")
        return _explain(args)

    paths = args.paths
    if not paths:
        paths = ["-"] if args.stdin_filename else ["."]
    lint_run = _Run(args)
    files, missing = collect_files(paths, lint_run.resolver)
    if missing:
        for p in missing:
            print(f"{prog}: error: path does not exist: {p}", file=sys.stderr)
        return 2

    if not files and not args.quiet:
        print(f"{prog}: warning: no .ppme files found in {' '.join(paths)}", file=sys.stderr)

    from ..output import FileReport

    reports: list[FileReport] = []
    diffs: list[str] = []
    fixed_total, io_error = 0, False
    stdin_fixed: str | None = None
    for path in files:
        try:
            data = _read(path)
        except OSError as e:
            print(f"{prog}: error: cannot read {path}: {e.strerror}", file=sys.stderr)
            io_error = True
            continue
        settings = lint_run.settings(path)
        shown = args.stdin_filename if (path == "-" and args.stdin_filename) else path
        if args.fix or args.diff:
            result, new_text, n_fixed, bom = fix_source(data, shown, settings)
            fixed_total += n_fixed
            if new_text is not None:
                if args.diff:
                    from ..fixes import unified_diff

                    diffs.append(unified_diff(_strict_text(data)[0], new_text, shown))
                elif path == "-":
                    stdin_fixed = new_text
                else:
                    from ..fixes import write_atomic

                    write_atomic(path, _encode(new_text, bom))
            elif path == "-" and args.fix:
                stdin_fixed = _strict_text(data)[0] if _strict_text(data) else data.decode("utf-8", "replace")
        else:
            result = lint_source(data, shown, settings)
        reports.append(FileReport(shown, result.diagnostics))

    if args.diff:
        sys.stdout.write("".join(diffs))
        if not args.quiet:
            print(f"Would fix {fixed_total} finding{'s' if fixed_total != 1 else ''}.", file=sys.stderr)
        return 2 if io_error else (1 if diffs else 0)

    # With --fix on standard input the fixed program goes to stdout, the findings to stderr.
    out = sys.stderr if stdin_fixed is not None else sys.stdout
    if stdin_fixed is not None:
        sys.stdout.write(stdin_fixed)
    if args.statistics:
        if args.output_format == "json":
            from ..output.json_format import statistics
        else:
            from ..output.text import statistics
        out.write(statistics(reports))
    else:
        from ..output import render

        out.write(render(args.output_format, reports))
    if args.output_format == "text" and not args.quiet and not args.statistics:
        print(_summary(reports, fixed_total if args.fix else None), file=out)

    if io_error:
        return 2
    if args.exit_zero:
        return 0
    return 1 if any(failing(r.diagnostics) for r in reports) else 0


def main(argv=None, prog: str = PROG) -> int:
    try:
        return run(argv, prog)
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `ppme-lint ... | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 1
    except Exception as e:  # noqa: BLE001 - a bug outside the passes: one line, not a traceback
        if os.environ.get("PPME_DEBUG"):
            raise
        print(f"{prog}: internal error: {type(e).__name__}: {e} (set PPME_DEBUG=1 for the traceback)", file=sys.stderr)
        return 2


# Collector thresholds for the one-shot ``ppme-lint`` process. Python's default starts a
# young collection every 700 allocations, so while the passes build and annotate a large
# IR the collector walks it again and again (~12 % of linting 10,000 lines). With a
# million, one such file is linted without a collection, and a run over many files still
# frees the IRs it is done with (they hold cycles) once a million allocations pile up.
ONE_SHOT_GC_THRESHOLD = (1_000_000, 10, 10)


def one_shot_gc() -> None:
    """The collector setting of the ``ppme-lint`` process (``bench/lint_speed.py`` uses it
    too, to time what the command does); a long-running process (the language server)
    keeps Python's default."""
    import gc

    gc.set_threshold(*ONE_SHOT_GC_THRESHOLD)


def console_main() -> None:
    """The ``ppme-lint`` command: ``main`` with the one-shot collector setting, then an
    immediate exit once the output is flushed. The IR of a large program holds reference
    cycles, and an ordinary exit would spend 0.4 s (10,000 lines) collecting them after
    every finding has been written."""
    one_shot_gc()
    try:
        rc = main()
    except SystemExit as e:  # argparse: --help, --version, usage errors
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        if isinstance(e.code, str):
            print(e.code, file=sys.stderr)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said there
            pass
    os._exit(rc)


if __name__ == "__main__":
    console_main()
