"""Python identifiers for ppme names: readable, ASCII, and unique within a module.

ppme names may be Greek (``γn``, ``ω``); Python would accept most of them, but it folds
identifiers with NFKC (``µ`` and ``μ`` become one name), so generated code spells every
non-ASCII letter by its Unicode name (``γn`` → ``gamman``, ``ω`` → ``omega``).
"""

from __future__ import annotations

import keyword
import re
import unicodedata


def ascii_name(name: str) -> str:
    out = []
    for ch in name:
        if ch.isascii() and (ch.isalnum() or ch == "_"):
            out.append(ch)
            continue
        try:
            words = unicodedata.name(ch).lower().split()
        except ValueError:
            out.append(f"u{ord(ch):04x}")
            continue
        # GREEK SMALL LETTER OMEGA -> omega; SUBSCRIPT TWO -> two
        word = words[-1]
        if "capital" in words:
            word = word.capitalize()
        out.append(re.sub(r"[^0-9A-Za-z_]", "", word))
    s = "".join(out) or "_"
    if s[0].isdigit():
        s = "_" + s
    if keyword.iskeyword(s):
        s += "_"
    return s


class Namer:
    """Hands out unique identifiers with a prefix per kind (``P_`` params, ``l_`` locals)."""

    def __init__(self) -> None:
        self.used: set[str] = set()

    def fresh(self, base: str) -> str:
        base = ascii_name(base)
        name, k = base, 1
        while name in self.used:
            k += 1
            name = f"{base}_{k}"
        self.used.add(name)
        return name
