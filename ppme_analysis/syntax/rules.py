"""The P family: diagnostics about the input itself (encoding, size, syntax).

They live here, next to the parser that reports them, and are re-exported by
``ppme_analysis.passes.parse`` (importing the pass registers them).
"""

from __future__ import annotations

from ..diagnostics import ERROR, Rule


class SyntaxError_(Rule):
    code = "P001"
    name = "syntax-error"
    template = "{message}"
    doc = """The text does not follow the grammar of the language. The message says what was
found and what the grammar expects at that point.

Bad:

    param dt: [s] = = 1e-4

Fixed:

    param dt: [s] = 1e-4
"""


class UnexpectedEOF(Rule):
    code = "P002"
    name = "unexpected-end-of-file"
    template = "unexpected end of file; expected {expected}"
    doc = """The file ends in the middle of a construct, usually because it was cut or a block
was left without its body.

Bad:

    timeloop step dt for 100:

Fixed:

    timeloop step dt for 100:
        euler c:
            ∂U/∂t = -U
"""


class InvalidCharacter(Rule):
    code = "P003"
    name = "invalid-character"
    template = "invalid character '{char}' ({codepoint}): no token of the language starts with it"
    doc = """A character that cannot start any token: not a letter, digit, operator, bracket,
quote or comment sign (for example `$`, `@`, `;`, a control character).

Bad:

    param cost = $5

Fixed:

    param cost = 5
"""


class NestingTooDeep(Rule):
    code = "P004"
    name = "nesting-too-deep"
    template = "nesting too deep: more than {limit} {what}"
    doc = """Brackets, blocks or an expression nest deeper than the parser allows. The limits
(100 brackets, 50 blocks, 150 expression levels) are far beyond any real scene; they keep
every tool in bounded time and memory on generated or corrupt input.

Bad:

    param x = ((((((((((((((((((((((((((((((( ... 1 ... )))))))))))))))))))))))))))))))

Fixed:

    param x = 1
"""


class InvalidEncoding(Rule):
    code = "P005"
    name = "invalid-encoding"
    template = "{message}"
    doc = """The file is not valid UTF-8 (for example it was saved as Latin-1). The bad bytes are
replaced by U+FFFD so the rest of the file is still checked. Save the file as UTF-8.

Bad (the byte 0xE9, a Latin-1 é):

    module caf\\xe9

Fixed (UTF-8 é, the bytes 0xC3 0xA9):

    module café
"""


class NulByte(Rule):
    code = "P006"
    name = "nul-byte"
    template = "NUL byte in the source (a binary file, or text saved as UTF-16?)"
    doc = """The file holds a NUL character (U+0000), which never occurs in program text: it is a
binary file or text in UTF-16. The NUL is read as a space so the rest is still checked.

Bad:

    param a = 1\\x00

Fixed:

    param a = 1
"""


class FileTooLarge(Rule):
    code = "P007"
    name = "file-too-large"
    template = "the file is {size} bytes, more than the limit of {limit}; it is not checked"
    doc = """The file is larger than 5 MB. ppme scenes are short programs; a file this big is
data or generated text, and is not parsed so that every tool stays fast.

Bad: a 6 MB file of parameters.

Fixed: split it, or keep data in files the scene reads (an `extern` function).
"""


class UnclosedBracket(Rule):
    code = "P008"
    name = "unclosed-bracket"
    template = "'{bracket}' is never closed; expected '{closer}'"
    doc = """An opening bracket `(` or `[` has no matching closing bracket before the item ends.
Newlines inside brackets are ignored, so the error is reported at the bracket.

Bad:

    param a = (1 + 2

Fixed:

    param a = (1 + 2)
"""


class BadIndentation(Rule):
    code = "P009"
    name = "bad-indentation"
    template = "bad indentation: {detail}"
    doc = """Blocks are marked by indentation, as in Python: a line ending in `:` must be
followed by a more indented block, and a dedent must return to the indentation of an
enclosing block.

Bad:

    init:
    let a = 1

Fixed:

    init:
        let a = 1
"""


class UnknownReduction(Rule):
    code = "P010"
    name = "unknown-reduction"
    template = "{func}(... for p in set) is not a reduction; use sum, mean, min, max or count(p in set)"
    doc = """Only `sum`, `mean`, `min` and `max` take a generator `expr for p in set`, and only
`count` takes `p in set`.

Bad:

    kinetic = total(0.5 m p.v · p.v for p in grains)

Fixed:

    kinetic = sum(0.5 m p.v · p.v for p in grains)
"""


class MalformedEquation(Rule):
    code = "P011"
    name = "malformed-equation"
    template = "{written} is not a time derivative; an equation is written ∂U/∂t = … (ASCII d(U)/dt = …)"
    doc = """An equation inside an integrator block gives the time derivative of a property.

Bad:

    ∂U/∂x = Du ∇²U

Fixed:

    ∂U/∂t = Du ∇²U
"""


class MalformedOperator(Rule):
    code = "P012"
    name = "malformed-operator"
    template = "{message}"
    doc = """A differential operator or a neighbour loop written with the wrong arguments:
`lap`, `grad`, `div` take one field, `diff(U, x)` a field and an axis x, y or z, and a pair
loop is `foreach q in neighbours(p)` or `neighbours(p, nlist)`.

Bad:

    ∂U/∂t = diff(U, w)

Fixed:

    ∂U/∂t = diff(U, x)
"""


class InvalidNumber(Rule):
    code = "P013"
    name = "invalid-number"
    template = "{message}"
    doc = """A number that cannot be represented: a float literal beyond about 1.8e308, an
integer literal of thousands of digits, or a unit exponent `(p/q)` with q = 0.

Bad:

    param big = 1e999

Fixed:

    param big = 1e300
"""


class BadBoundaryAxis(Rule):
    code = "P014"
    name = "bad-boundary-axis"
    template = "{message}"
    doc = """In the block form of `domain`, each line names one axis of the domain (x, y, z, as
many as the domain has intervals), once.

Bad:

    domain box = [0, 1] x [0, 1] [m]:
        z: periodic

Fixed:

    domain box = [0, 1] x [0, 1] [m]:
        y: periodic
"""


class UnterminatedString(Rule):
    code = "P015"
    name = "unterminated-string"
    template = "unterminated string: a string must end with \" on the same line"
    doc = """A string literal starts with `"` and must end with `"` on the same line (write `\\"`
for a quote inside it).

Bad:

    module gs "Gray-Scott

Fixed:

    module gs "Gray-Scott"
"""


class StatementTooLong(Rule):
    code = "P016"
    name = "statement-too-long"
    template = "more than {limit} tokens in one statement; the rest of the item is not read"
    doc = """One statement or declaration (a logical line: newlines inside brackets do not end
it) holds more than 5000 tokens. No scene needs that; the limit keeps every tool in bounded
time on generated or corrupt input. Split the expression with `let`.

Bad:

    param a = 1 + 1 + 1 + ... (thousands of terms)

Fixed:

    param a = 3000
"""


P_RULES = (
    SyntaxError_,
    UnexpectedEOF,
    InvalidCharacter,
    NestingTooDeep,
    InvalidEncoding,
    NulByte,
    FileTooLarge,
    UnclosedBracket,
    BadIndentation,
    UnknownReduction,
    MalformedEquation,
    MalformedOperator,
    InvalidNumber,
    BadBoundaryAxis,
    UnterminatedString,
    StatementTooLong,
)

assert all(r.severity == ERROR for r in P_RULES)
