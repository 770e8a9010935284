"""Unit names to dimensions, through pint, with a persistent cache.

pint knows the names (SI units, prefixes, derived units such as N, J, Pa, angles such as
``deg`` = π/180 rad, which is dimensionless); ppme only needs, for each name, its SI
dimension and scale factor (``mm`` → ``[0.001 m]``). Importing pint and building its
registry takes about 0.6 s, more than a whole lint is allowed, so every answer is stored
in a JSON file (``$PPME_UNITS_CACHE``, else ``$XDG_CACHE_HOME/ppme/units.json``, else
``~/.cache/ppme/units.json``) keyed by the installed pint version
(``{"format": 2, "versions": {"0.25.3": {"N": [1.0, ["1", "1", "-2", ...]], ...}}}``). A warm lint reads that
file and never imports pint. Names pint does not know are cached too (as errors), so a
typo does not pay for pint on every run either.

User units (``unit lj_sigma = 3.4e-10 [m]``) are resolved by the units pass from their
definitions through ``UnitScope``; they shadow pint's names and never reach the cache.
"""

from __future__ import annotations

import json
import os
import re

from .dims import BASE_UNITS, DIMENSIONLESS, Dim, from_json, from_pint_dimensionality, to_json

CACHE_FORMAT = 2

# A unit name is one identifier-like word; anything else never goes to pint (whose parser
# would evaluate expressions).
_NAME_RE = re.compile(r"^[^\W\d]\w*$")

# Names resolved whenever pint has to be loaded anyway, so later programs using them start warm.
COMMON_UNITS = (
    "m cm mm um µm nm km g kg mg s ms us µs ns ps min h hour day A mA K kelvin mol mmol cd "
    "N kN mN J kJ MJ eV keV W kW Pa kPa MPa GPa bar atm Hz kHz MHz C V mV ohm F H T Wb L mL "
    "rad deg degree sr percent angstrom Å au lightyear inch ft mile lb gram meter second "
    "newton joule pascal watt hertz liter"
).split()


class UnitError(Exception):
    """A unit name that cannot be used (unknown, offset, outside SI)."""


def cache_path() -> str:
    env = os.environ.get("PPME_UNITS_CACHE")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "ppme", "units.json")


def pint_version() -> str:
    """The installed pint's version, found without importing pint (importlib.metadata alone
    costs 60 ms): the ``pint-X.dist-info`` folder next to the package."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("pint")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin:
        return "absent"
    pkg = os.path.dirname(spec.origin)
    site = os.path.dirname(pkg)
    try:
        for entry in os.listdir(site):
            low = entry.lower()
            if low.startswith("pint-") and low.endswith((".dist-info", ".egg-info")):
                return entry[5:].rsplit(".", 1)[0].split("-")[0]
    except OSError:
        pass
    # an unusual install (source tree): the package file's mtime still changes with it
    try:
        return f"mtime-{os.stat(spec.origin).st_mtime_ns}"
    except OSError:
        return "unknown"


class UnitDB:
    """Answers ``lookup(name) -> Dim`` (with scale), raising UnitError for unusable names."""

    def __init__(self, path: str | None = None, persistent: bool = True):
        self.path = path or cache_path()
        self.persistent = persistent
        self._entries: dict[str, object] = {}  # name -> [scale, exps] | {"error": msg}
        # name -> its Dim, decoded once per process: decoding an entry (seven Fractions
        # read from strings, then interned) costs more than the rest of a look-up
        self._dims: dict[str, Dim] = {}
        self._new: dict[str, object] = {}
        self._registry = None
        self._version: str | None = None
        self._loaded = False
        self.pint_loaded = False  # whether this DB imported pint (tests look at it)

    # ------------------------------------------------------------------ cache file

    @property
    def version(self) -> str:
        if self._version is None:
            self._version = pint_version()
        return self._version

    def _read(self) -> dict:
        """The cache file's answers per pint version ({} when absent or unreadable)."""
        try:
            with open(self.path, encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, ValueError):
            return {}
        if not isinstance(data, dict) or data.get("format") != CACHE_FORMAT:
            return {}
        versions = data.get("versions")
        if not isinstance(versions, dict):
            return {}
        return {v: e for v, e in versions.items() if isinstance(e, dict)}

    def _load(self) -> None:
        self._loaded = True
        if self.persistent:
            self._entries = dict(self._read().get(self.version, {}))

    def save(self) -> None:
        """Write new answers (merged with what another process may have written meanwhile).
        Each pint version keeps its own answers in the one file, so a pre-commit
        environment with another pint does not evict this one's. Failure to write
        (read-only home, say) only costs speed, so it is silent."""
        if not self._new or not self.persistent:
            return
        versions = self._read()
        entries = dict(versions.get(self.version, {}))
        entries.update(self._new)
        versions[self.version] = entries
        if len(versions) > 4:  # old pints: drop all but the newest few written
            for old in list(versions)[: len(versions) - 4]:
                if old != self.version:
                    del versions[old]
        payload = {"format": CACHE_FORMAT, "versions": versions}
        import tempfile  # only when writing: it imports random, shutil, ...

        tmp = None
        try:
            folder = os.path.dirname(self.path) or "."
            os.makedirs(folder, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".units-", suffix=".json", dir=folder)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(payload, f, ensure_ascii=False, sort_keys=True)
            os.replace(tmp, self.path)  # atomic: parallel linters never read half a file
        except OSError:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
            return
        self._new.clear()

    # ------------------------------------------------------------------ look-up

    def lookup(self, name: str) -> Dim:
        d = self._dims.get(name)
        if d is None:
            d = self._dims[name] = self._decode(name)  # (an unusable name raises: not kept)
        return d

    def _decode(self, name: str) -> Dim:
        entry = _builtin_entry(name)
        if entry is None:
            if not self._loaded:
                self._load()
            entry = self._entries.get(name)
            if entry is None:
                entry = self._resolve_with_pint(name)
                self._entries[name] = entry
                self._new[name] = entry
        if isinstance(entry, dict):
            raise UnitError(str(entry.get("error", f"unknown unit '{name}'")))
        try:
            return from_json(entry)
        except (TypeError, ValueError, ZeroDivisionError):
            # a damaged cache entry: ask pint again and overwrite it
            entry = self._resolve_with_pint(name)
            self._entries[name] = entry
            self._new[name] = entry
            if isinstance(entry, dict):
                raise UnitError(str(entry.get("error", f"unknown unit '{name}'"))) from None
            return from_json(entry)

    def _pint(self):
        if self._registry is None:
            import pint  # the slow part; only on a cache miss

            self.pint_loaded = True
            self._registry = pint.UnitRegistry()
            # Warm the cache with the usual names while the registry is loaded anyway.
            for n in COMMON_UNITS:
                if n not in self._entries and _builtin_entry(n) is None:
                    e = self._ask_pint(self._registry, n)
                    self._entries[n] = e
                    self._new[n] = e
        return self._registry

    def _resolve_with_pint(self, name: str):
        if not _NAME_RE.match(name):
            return {"error": f"'{name}' is not a unit name"}
        try:
            reg = self._pint()
        except ImportError:
            # no answer to cache: pint may be installed later
            return {"error": f"unknown unit '{name}' (pint is not installed)"}
        return self._ask_pint(reg, name)

    @staticmethod
    def _ask_pint(reg, name: str):
        try:
            one = reg.Quantity(1.0, name).to_base_units()
            two = reg.Quantity(2.0, name).to_base_units()
        except Exception:  # pint raises several kinds for a bad name
            return {"error": f"unknown unit '{name}'"}
        scale = float(one.magnitude)
        if abs(float(two.magnitude) - 2 * scale) > 1e-12 * abs(scale) + 1e-300:
            return {"error": f"'{name}' is an offset unit (like degC); use an absolute unit such as K"}
        d = from_pint_dimensionality(one.dimensionality, scale)
        if d is None:
            return {"error": f"'{name}' has a dimension outside the SI base dimensions"}
        return to_json(d)


def _builtin_entry(name: str):
    # The SI base units and "1" need no pint at all.
    if name in _BASE:
        return _BASE[name]
    return None


_BASE = {u: to_json(Dim({u: 1})) for u in BASE_UNITS}
_BASE["1"] = to_json(DIMENSIONLESS)

_default_db: UnitDB | None = None


def default_db() -> UnitDB:
    """The process-wide database (one cache file read per process)."""
    global _default_db
    if _default_db is None:
        _default_db = UnitDB()
    return _default_db


class UnitScope:
    """Unit names visible to one program: its ``unit`` definitions over the database."""

    def __init__(self, db: UnitDB | None = None, user: dict[str, Dim] | None = None):
        self.db = db or default_db()
        self.user: dict[str, Dim] = dict(user or {})

    def lookup(self, name: str) -> Dim:
        d = self.user.get(name)
        if d is not None:
            return d
        return self.db.lookup(name)

    def resolve(self, unit) -> tuple[Dim | None, list[tuple[str, str]]]:
        """The Dim of an ``ir.Unit`` (scale included) and the (name, reason) of every term
        that could not be resolved (the Dim is None when there is one)."""
        result = DIMENSIONLESS.with_scale(float(unit.scale)) if unit.scale != 1 else DIMENSIONLESS
        errors: list[tuple[str, str]] = []
        for name, exp in unit.terms:
            try:
                d = self.lookup(name)
            except UnitError as e:
                errors.append((name, str(e)))
                continue
            result = result * (d if exp == 1 else d ** exp)
        return (None if errors else result), errors


def parse_unit_text(text: str, scope: UnitScope | None = None) -> Dim:
    """The Dim of unit text such as ``m/s^2``, ``kg m^2``, ``J/(kg K)``, ``m^(1/2)``, ``1``
    (the syntax inside ``[...]``); for command-line values like ``--param dt=5e-5[s]``.
    Raises UnitError."""
    from fractions import Fraction

    scope = scope or UnitScope()
    tokens = re.findall(r"\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|[^\W\d]\w*|\*\*|[()*/^·⁻⁰¹²³⁴⁵⁶⁷⁸⁹-]", text)
    if "".join(tokens) != re.sub(r"\s+", "", text):
        raise UnitError(f"cannot read unit '{text}'")
    pos = 0
    sup = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")

    def peek():
        return tokens[pos] if pos < len(tokens) else None

    def take():
        nonlocal pos
        pos += 1
        return tokens[pos - 1]

    def exponent() -> Fraction:
        t = peek()
        if t in ("^", "**"):
            take()
            if peek() == "(":
                take()
                num = take()
                sign = 1
                if num == "-":
                    sign, num = -1, take()
                den = "1"
                if peek() == "/":
                    take()
                    den = take()
                if take() != ")":
                    raise UnitError(f"cannot read unit '{text}'")
                return sign * Fraction(int(num), int(den))
            sign = 1
            if peek() == "-":
                take()
                sign = -1
            return sign * Fraction(int(take()))
        if t is not None and t in "⁻⁰¹²³⁴⁵⁶⁷⁸⁹":
            s = ""
            while peek() is not None and peek() in "⁻⁰¹²³⁴⁵⁶⁷⁸⁹":
                s += take()
            return Fraction(int(s.translate(sup)))
        return Fraction(1)

    def factor() -> Dim:
        t = take()
        if t == "(":
            d = product()
            if take() != ")":
                raise UnitError(f"cannot read unit '{text}'")
        elif re.match(r"^[\d.]", t):
            d = DIMENSIONLESS.with_scale(float(t))
        else:
            d = scope.lookup(t)
        return d ** exponent()

    def product() -> Dim:
        d = DIMENSIONLESS
        while peek() is not None and peek() != ")":
            if peek() in ("*", "·"):
                take()
                continue
            if peek() == "/":
                take()
                d = d / factor()
            else:
                d = d * factor()
        return d

    try:
        d = product()
    except (IndexError, ValueError, TypeError, ZeroDivisionError):
        raise UnitError(f"cannot read unit '{text}'") from None
    if pos != len(tokens):
        raise UnitError(f"cannot read unit '{text}'")
    return d


_QUANTITY_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def parse_quantity(text: str, scope: UnitScope | None = None) -> tuple[float, Dim]:
    """A number with an optional unit, as on a command line: ``5e-5s``, ``5e-5 [s]``,
    ``2.5 m/s``, ``3``. Returns (SI value, SI dimension). Raises UnitError."""
    m = _QUANTITY_RE.match(text)
    if m is None:
        raise UnitError(f"cannot read quantity '{text}': it must start with a number")
    value = float(m.group(1))
    unit = m.group(2)
    if unit.startswith("[") and unit.endswith("]"):
        unit = unit[1:-1].strip()
    if not unit:
        return value, DIMENSIONLESS
    d = parse_unit_text(unit, scope)
    return value * d.scale, d.base
