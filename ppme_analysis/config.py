"""``[tool.ppme.lint]`` settings and rule selection, shared by ``ppme-lint`` and ``ppme-lsp``.

The settings of a file come from the nearest ``pyproject.toml`` above it that has a
``[tool.ppme.lint]`` table (as ruff looks for ``[tool.ruff]``); a ``pyproject.toml`` without
one is skipped. Keys (kebab-case, snake_case accepted too)::

    [tool.ppme.lint]
    select = ["U", "T001"]          # code prefixes; default: every rule
    extend-select = ["A"]           # added to select (A: also run the accuracy pass)
    ignore = ["L002"]
    per-file-ignores = { "examples/bad/*" = ["L"] }
    exclude = ["generated", "old/*.ppme"]
    show-info = false               # also report info-severity findings

A file can carry its own selection in comment lines of their own, e.g.
``# ppme-lint: extend-select = A001`` (keys ``select``, ``extend-select``, ``ignore``); they
apply after the configuration file and before the command line.

Rule selection works like ruff's: selectors are code prefixes (``U``, ``U00``, ``U001``) or
``ALL``. Sources are layered (the config file, the file's own directives, the command line,
then per-file ignores); a layer with ``select`` starts over, ``extend-select`` adds, ``ignore`` removes,
and inside one layer the more specific selector wins (ignore wins a tie).
"""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path

ALL = "ALL"

# Directories never searched when recursing into a folder (ruff's defaults, roughly).
DEFAULT_EXCLUDE = (
    ".git",
    ".hg",
    ".svn",
    ".venv",
    "venv",
    ".tox",
    ".nox",
    "__pycache__",
    "node_modules",
    ".mypy_cache",
    ".pytest_cache",
    ".hypothesis",
)

_KEYS = {
    "select": "select",
    "ignore": "ignore",
    "extend-select": "extend_select",
    "per-file-ignores": "per_file_ignores",
    "exclude": "exclude",
    "show-info": "show_info",
}
_KEYS.update({k.replace("-", "_"): v for k, v in list(_KEYS.items())})


class ConfigError(Exception):
    """A configuration or usage error: ``ppme-lint`` prints it and exits 2."""


class LintConfig:
    """What one ``[tool.ppme.lint]`` table says (all fields optional).

    A plain class, not a dataclass: ``ppme-lint`` imports this module on every start and
    each dataclass costs about a millisecond to create."""

    __slots__ = ("select", "extend_select", "ignore", "per_file_ignores", "exclude", "show_info", "root", "source", "tool")

    def __init__(
        self,
        select: list[str] | None = None,
        extend_select: list[str] | None = None,
        ignore: list[str] | None = None,
        per_file_ignores: dict[str, list[str]] | None = None,
        exclude: list[str] | None = None,
        show_info: bool = False,
        root: Path | None = None,  # the folder of the pyproject.toml (patterns are relative to it)
        source: Path | None = None,  # the pyproject.toml itself, None for the defaults
        tool: dict | None = None,  # the whole [tool.ppme] table, handed to the passes
    ):
        self.select = select
        self.extend_select = list(extend_select or ())
        self.ignore = list(ignore or ())
        self.per_file_ignores = dict(per_file_ignores or {})
        self.exclude = list(exclude or ())
        self.show_info = show_info
        self.root = root
        self.source = source
        self.tool = dict(tool or {})

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={getattr(self, k)!r}" for k in self.__slots__)
        return f"LintConfig({items})"


# ------------------------------------------------------------------ reading pyproject.toml


def _str_list(value, key: str, where: str) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: `{key}` must be a list of strings")
    return list(value)


def parse_lint_table(table: dict, where: str = "[tool.ppme.lint]") -> LintConfig:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    cfg = LintConfig()
    for key, value in table.items():
        attr = _KEYS.get(key)
        if attr is None:
            known = ", ".join(k for k in _KEYS if "_" not in k)
            raise ConfigError(f"{where}: unknown key `{key}` (known: {known})")
        if attr == "show_info":
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: `{key}` must be true or false")
            cfg.show_info = value
        elif attr == "per_file_ignores":
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: `{key}` must be a table of glob = [codes]")
            cfg.per_file_ignores = {
                str(pat): _str_list(codes, f"{key}.{pat}", where) for pat, codes in value.items()
            }
        else:
            setattr(cfg, attr, _str_list(value, key, where))
    return cfg


def load_pyproject(path: Path) -> LintConfig | None:
    """The ``[tool.ppme.lint]`` of one pyproject.toml, None when it has none."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    if b"ppme" not in raw:
        return None  # no [tool.ppme...] table can be in it: skip the TOML parser (cold start)
    import tomllib

    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    tool = data.get("tool")
    tool = tool.get("ppme") if isinstance(tool, dict) else None
    if not isinstance(tool, dict) or "lint" not in tool:
        return None
    cfg = parse_lint_table(tool["lint"], f"{path}: [tool.ppme.lint]")
    cfg.root = path.parent
    cfg.source = path
    cfg.tool = tool
    return cfg


def load_config_file(path: str | os.PathLike) -> LintConfig:
    """``--config FILE``: a pyproject.toml (its [tool.ppme.lint]) or a bare TOML table."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {path}")
    cfg = load_pyproject(p)
    if cfg is None:
        import tomllib

        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: invalid TOML: {e}") from None
        cfg = parse_lint_table(data, str(path))
        cfg.root, cfg.source = p.parent.resolve(), p
    return cfg


class ConfigResolver:
    """Finds (and caches, per folder) the settings that apply to a path."""

    def __init__(self, fixed: LintConfig | None = None):
        self.fixed = fixed
        self._by_dir: dict[Path, LintConfig] = {}

    def for_path(self, path: str | os.PathLike) -> LintConfig:
        if self.fixed is not None:
            return self.fixed
        p = Path(os.path.abspath(path))
        start = p if p.is_dir() else p.parent
        seen = []
        d = start
        while True:
            if d in self._by_dir:
                cfg = self._by_dir[d]
                break
            seen.append(d)
            candidate = d / "pyproject.toml"
            cfg = load_pyproject(candidate) if candidate.is_file() else None
            if cfg is not None:
                break
            if d.parent == d:
                cfg = LintConfig(root=Path.cwd())
                break
            d = d.parent
        for s in seen:
            self._by_dir[s] = cfg
        return cfg


# ------------------------------------------------------------------ paths


def relative_to_root(path: str | os.PathLike, root: Path | None) -> str:
    p = os.path.abspath(path)
    if root is not None:
        try:
            return Path(p).relative_to(root).as_posix()
        except ValueError:
            pass
    return Path(p).as_posix()


def path_matches(path: str | os.PathLike, patterns, root: Path | None) -> bool:
    """Does a glob match the path? A pattern without ``/`` matches any path component
    (``generated`` excludes every folder of that name); one with ``/`` matches the path
    relative to the config's folder, or any of that path's parent folders."""
    if not patterns:
        return False
    rel = relative_to_root(path, root)
    parts = rel.split("/")
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    for pat in patterns:
        pat = pat.rstrip("/")
        if pat.startswith("./"):
            pat = pat[2:]
        if "/" in pat:
            if any(fnmatch.fnmatchcase(pre, pat) for pre in prefixes):
                return True
        elif any(fnmatch.fnmatchcase(part, pat) for part in parts):
            return True
    return False


def is_excluded(path: str | os.PathLike, cfg: LintConfig) -> bool:
    return path_matches(path, cfg.exclude, cfg.root)


# ------------------------------------------------------------------ rule selection


class Layer:
    """One source of selectors (a config file, the command line, per-file ignores)."""

    __slots__ = ("select", "extend_select", "ignore")

    def __init__(self, select: tuple[str, ...] | None = None, extend_select: tuple[str, ...] = (),
                 ignore: tuple[str, ...] = ()):
        self.select = tuple(select) if select is not None else None
        self.extend_select = tuple(extend_select)
        self.ignore = tuple(ignore)

    def __repr__(self) -> str:
        return f"Layer(select={self.select!r}, extend_select={self.extend_select!r}, ignore={self.ignore!r})"


def _specificity(selectors, code: str) -> tuple[int, str | None]:
    """Length of the longest selector matching ``code`` (ALL counts 0), -1 if none."""
    best, which = -1, None
    for s in selectors:
        n = 0 if s == ALL else (len(s) if code.startswith(s) else -1)
        if n > best:
            best, which = n, s
    return best, which


class RuleSelection:
    """Which codes are reported, and which were selected explicitly (by a code prefix,
    not by default or ``ALL``): info-severity rules are reported only when selected
    explicitly or with ``show_info``."""

    def __init__(self, layers: list[Layer], show_info: bool = False):
        self.layers = list(layers)
        self.show_info = show_info
        self._cache: dict[str, tuple[bool, bool]] = {}

    def _decide(self, code: str) -> tuple[bool, bool]:
        if code in self._cache:
            return self._cache[code]
        enabled, explicit = True, False  # the default selection is every rule
        for layer in self.layers:
            chosen = list(layer.select or ()) + list(layer.extend_select)
            sel, which = _specificity(chosen, code)
            ign, _ = _specificity(layer.ignore, code)
            if sel >= 0 and sel > ign:
                enabled, explicit = True, which != ALL
            elif ign >= 0:
                enabled, explicit = False, False
            elif layer.select is not None:  # select starts over: unmatched codes drop out
                enabled, explicit = False, False
        self._cache[code] = (enabled, explicit)
        return enabled, explicit

    def enabled(self, code: str, severity: str = "error") -> bool:
        on, explicit = self._decide(code)
        if not on:
            return False
        if severity == "info":
            return self.show_info or explicit
        return True

    def selectors(self) -> list[str]:
        out = []
        for layer in self.layers:
            out += list(layer.select or ()) + list(layer.extend_select) + list(layer.ignore)
        return out

    def explicit_selectors(self) -> list[str]:
        """Every select/extend-select entry that names codes (not ``ALL``)."""
        return [
            s
            for layer in self.layers
            for s in list(layer.select or ()) + list(layer.extend_select)
            if s != ALL
        ]

    def explicitly_selects_family(self, letter: str) -> bool:
        """True when some select/extend-select names a code of this family (``A``, ``A0``,
        ``A001``), so the pass that reports it must run."""
        return any(
            s != ALL and s.startswith(letter)
            for layer in self.layers
            for s in list(layer.select or ()) + list(layer.extend_select)
        )


def split_codes(values) -> list[str]:
    """``["U001,T", "L"]`` -> ``["U001", "T", "L"]`` (command-line lists)."""
    out = []
    for v in values or ():
        out += [c.strip() for c in v.split(",") if c.strip()]
    return out


def validate_selectors(selectors, known_codes) -> list[str]:
    """The selectors that match no known code (``ALL`` is always valid)."""
    known = list(known_codes)
    return [
        s for s in selectors if s != ALL and not any(code.startswith(s) for code in known)
    ]


def per_file_ignores(path: str | os.PathLike, cfg: LintConfig) -> list[str]:
    codes: list[str] = []
    for pat, pat_codes in cfg.per_file_ignores.items():
        if path_matches(path, [pat], cfg.root):
            codes += pat_codes
    return codes


# ------------------------------------------------------------------ directives in the file

# ``# ppme-lint: extend-select = A001`` on a comment line of its own: per-file settings
# carried by the file itself (as mypy's ``# mypy:`` comments), so that a program can opt in
# to the accuracy family wherever it is linted, with or without a pyproject.toml.
INLINE_PREFIX = "ppme-lint:"
_INLINE_KEYS = {"select": "select", "extend-select": "extend_select", "ignore": "ignore"}


class InlineDirective:
    __slots__ = ("line", "key", "codes")

    def __init__(self, line: int, key: str, codes: list[str]):
        self.line, self.key, self.codes = line, key, codes


def inline_directives(text: str) -> list[InlineDirective]:
    """The ``# ppme-lint: KEY = CODES`` comment lines of a file. Raises ConfigError
    (``path:line``-free; the caller adds the path) for a malformed one."""
    if INLINE_PREFIX not in text:
        return []
    out = []
    for number, line in enumerate(text.split("\n"), start=1):
        stripped = line.strip()
        if not stripped.startswith("#"):
            continue
        body = stripped[1:].strip()
        if not body.startswith(INLINE_PREFIX):
            continue
        setting = body[len(INLINE_PREFIX):]
        key, eq, value = setting.partition("=")
        key = key.strip().replace("_", "-")
        if not eq or key not in _INLINE_KEYS:
            raise ConfigError(
                f"{number}: malformed directive `{stripped}`; write `# ppme-lint: "
                "select|extend-select|ignore = CODE[, CODE]`"
            )
        codes = value.replace(",", " ").split()
        if not codes:
            raise ConfigError(f"{number}: `{stripped}` names no code")
        out.append(InlineDirective(number, key, codes))
    return out


def inline_layer(directives: list[InlineDirective]) -> Layer | None:
    if not directives:
        return None
    select: list[str] | None = None
    extend: list[str] = []
    ignore: list[str] = []
    for d in directives:
        if d.key == "select":
            select = (select or []) + d.codes
        elif d.key == "extend-select":
            extend += d.codes
        else:
            ignore += d.codes
    return Layer(tuple(select) if select is not None else None, tuple(extend), tuple(ignore))
