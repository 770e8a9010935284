"""The stability pass: time-step and neighbour-list limits the scene implies (S family).

Every limit is computed from the scene's values (``ppme_analysis.scene``), named in the
message with the values it used, and recorded in ``ctx.facts["stability"]["limits"]`` so
``ppme run`` can show it: one dict per limit with ``check`` (diffusion | collision | pair |
ghost | cutoff), ``rule`` (its S code), ``method``, ``formula``, ``values`` (the SI scene
values used, by name), ``limit`` (SI; None where there is none), ``dt``, ``ok``, ``line``
and ``text`` (one line for people), plus ``t_c``, ``period``, ``width``, ``equation`` where
they apply. ``ctx.facts["stability"]["dt"]`` is the scene's time step. Checks:

- explicit diffusion: ``dt ≤ c · h²/(2·d·D)`` for each ``D ∇²X`` term of an integrator
  block (forward Euler c = 1, rk4 c = 2.785/2; leapfrog and verlet are not for diffusion);
- DEM: the collision time of the contact law ``kn δ n`` (linear or with the Hertz factor
  ``sqrt(δ/(2R))``) against ``dt ≤ t_c/50``;
- pair potentials: the oscillation period at the potential minimum (``dt ≤ period/20``);
- neighbour lists: cut-off below the interaction range, zero skin, ghost width above half
  a periodic box.
"""

from __future__ import annotations

import contextvars
import math
import re

from .. import ir
from ..diagnostics import ERROR, WARNING, Fix, Rule, TextEdit
from ..scene import POINT, Evaluator, Scene, SceneError, evaluate, ir_text
from . import Context, Pass
from .liveness import no_gc

# Real-axis stability interval [-c_max, 0] of each explicit method: forward Euler 2,
# classical rk4 2.785 (2.78529...). The diffusion limit is c_max/2 · h²/(2·d·D), since the
# largest eigenvalue of the discrete Laplacian is 4·d/h² (times D).
REAL_AXIS_INTERVAL = {"euler": 2.0, "rk4": 2.785}
DEM_STEPS_PER_COLLISION = 50  # dt ≤ t_c/50: the usual DEM rule (≥ 50 steps per contact)
PAIR_STEPS_PER_PERIOD = 20  # dt ≤ period/20 at the potential minimum (see S004's doc)
_EVAL_ERRORS = (SceneError, ArithmeticError, ValueError, TypeError, IndexError, KeyError,
                AttributeError, RecursionError)


def _floor_2(x: float) -> str:
    """``x`` rounded down to two significant figures (1.66 → 1.6, 5.84e-4 → 0.00058)."""
    e = math.floor(math.log10(x)) - 1
    mant = math.floor(x / 10.0**e)  # never rounded up: the fixed step stays below x
    if mant * 10.0**e > x:
        mant -= 1
    return f"{mant * 10.0**e:.2g}" if e < 0 else str(mant * 10**e)


def _g(x: float) -> str:
    """Three significant figures, as messages show scene values."""
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)
    return f"{x:.3g}"


# --------------------------------------------------------------------------- rules


class DiffusionStepTooLarge(Rule):
    code = "S001"
    name = "diffusion-step-too-large"
    severity = ERROR
    template = "dt = {dt} exceeds the {method} diffusion limit {limit} = {formula} of ∂{target}/∂t with {values}"
    doc = """\
The time step exceeds the explicit diffusion limit of the integrator.

An explicit method applied to `∂X/∂t = D ∇²X` on particles of spacing `h` in `d`
dimensions is stable only while `dt ≤ c · h²/(2·d·D)`: the discrete Laplacian's largest
eigenvalue is `4·d·D/h²`, and it must stay inside the method's real stability interval
`[-2c, 0]`: forward Euler c = 1, rk4 c = 2.785/2. The check uses the scene's values of `h`
(the spacing of the set's layout: `L/n` of a grid), `d` (the domain's dimension) and `D`
(every param coefficient of a `∇²` term).

Bad (h = 2.5/256 m, rk4 limit 1.66 s):

    param dt: [s] = 2
    ...
    rk4 c:
        ∂U/∂t = Du ∇²U - rate U V² + F (1 - U)

Fixed: `param dt: [s] = 1`.
"""


class IntegratorNotForDiffusion(Rule):
    code = "S002"
    name = "integrator-not-for-diffusion"
    severity = WARNING
    template = ("{method} is not suited to the diffusion term {term} of ∂{target}/∂t: use euler "
                "(dt ≤ {formula} = {limit} with {values}) or rk4")
    doc = """\
A leapfrog or velocity-Verlet block integrates a diffusion term.

leapfrog and verlet are symplectic methods for second-order (Newtonian) motion; a
diffusion equation `∂X/∂t = D ∇²X` is first order and dissipative, and these methods have
no stability guarantee for it. Use `euler` (stable for `dt ≤ h²/(2·d·D)`) or `rk4`
(`dt ≤ 2.785/2 · h²/(2·d·D)`).

Bad:

    leapfrog c:
        ∂U/∂t = Du ∇²U

Fixed:

    rk4 c:
        ∂U/∂t = Du ∇²U
"""


class CollisionStepTooLarge(Rule):
    code = "S003"
    name = "collision-step-too-large"
    severity = WARNING
    template = "dt = {dt} exceeds t_c/{steps} = {limit}: {collision}; the largest safe dt is {limit}"
    doc = """\
The time step is longer than 1/50 of the DEM collision time.

The pass finds the contact law in neighbour loops: a normal spring `kn δ n` (a param
times the overlap `δ = 2R - r` times the normal), and the grain mass (the divisor of the
force in `∂v/∂t = F / m`, or a `meff` param). The collision time is
- linear spring: `t_c = π / sqrt(kn/m_eff)` (m_eff = m/2 for two equal grains);
- with the Hertz factor `sqrt(δ/(2R))`, i.e. `F = K δ^(3/2)`, `K = kn/sqrt(2R)`: the
  Hertzian contact duration `t_c = 2.943 · δmax / v` with the largest overlap
  `δmax = (5 m_eff v² / (4 K))^(2/5)`, at the reference impact speed `v = sqrt(2 g H)`,
  the free-fall speed over the domain height `H` (the extent along gravity's main axis).
Damping (`γn`) only lengthens the contact, so the undamped time is the safe bound. A step
above `t_c/50` resolves a contact with fewer than 50 steps: overlaps overshoot and energy
is not conserved.

Bad (t_c = 0.0292 s):

    timeloop step 5e-3 [s] for 20000:

Fixed: `timeloop step 1e-4 [s] for 20000:` (≤ t_c/50 = 5.84e-4 s).
"""


class PairStepTooLarge(Rule):
    code = "S004"
    name = "pair-step-too-large"
    severity = WARNING
    template = ("dt = {dt} exceeds period/{steps} = {limit} of the pair force: at the potential "
                "minimum r_min = {r_min} the stiffness is k = -dF/dr = {k}, period "
                "2π·sqrt({mass}/k) = {period} ({values})")
    doc = """\
The time step is longer than 1/20 of the oscillation period of the pair potential.

The pass evaluates the pair force of a neighbour loop at the scene's values along a line
(the two particles at rest, distance r), finds the potential minimum `r_min` (where the
force turns from repulsive to attractive) and its stiffness `k = -dF/dr` there, and takes
the period `2π·sqrt(m/k)` of a particle of mass `m` (the divisor of the force in the
integrator) in that well. For Lennard-Jones `r_min = 2^(1/6) σ`, `k = 57.15 ε/σ²`, so the
period is `0.831 σ sqrt(m/ε)`. Velocity Verlet is stable below period/π; 1/20 of the
period leaves the margin the stiffer repulsive wall needs (hot collisions probe it). The
standard `in.lj` step 0.005 is period/166.

Bad:

    param dt: [1] = 0.05

Fixed: `param dt: [1] = 0.005`.
"""


class CutoffBelowInteractionRange(Rule):
    code = "S005"
    name = "cutoff-below-interaction-range"
    severity = ERROR
    template = ("the loop interacts up to {reach} ({test}) but the cut-off of {nlist} is {cutoff}: "
                "pairs between {cutoff} and {reach} are missed")
    doc = """\
A neighbour loop interacts with pairs farther apart than its list's cut-off.

The list only guarantees the pairs within `cutoff`; the loop's range is read from its
test (`if r2 < rc²`, `if r < rc`, or an overlap `δ = 2R - r` with `if δ > 0`). Pairs
between the cut-off and that range are missed at random, depending on when the list was
last rebuilt.

Bad:

    neighbours nb of atoms cutoff 2.0 σ skin 0.3 σ
    ...
            if r2 < rc²:          # rc = 2.5 σ

Fixed: `neighbours nb of atoms cutoff rc skin 0.3 σ`.
"""


class ZeroSkin(Rule):
    code = "S006"
    name = "zero-skin"
    severity = WARNING
    template = ("neighbour list {nlist} (cut-off {cutoff}) has {what}: a Verlet list with no skin "
                "must be rebuilt every step")
    doc = """\
A neighbour list has no skin.

A Verlet list is rebuilt when a particle has moved more than half its skin; with no skin
it must be rebuilt every step, which costs a cell-list pass per step and defeats the list.
Give a skin of a few tenths of the cut-off.

Bad:

    neighbours nb of atoms cutoff rc skin 0

Fixed: `neighbours nb of atoms cutoff rc skin 0.3 σ`.
"""


class GhostWiderThanHalfBox(Rule):
    code = "S007"
    name = "ghost-wider-than-half-box"
    severity = ERROR
    template = ("ghost width cut-off + skin = {cutoff} + {skin} = {width} of {nlist} is more than "
                "half the periodic {axis} extent of {domain}, {extent}/2 = {half}: the minimum "
                "image breaks")
    doc = """\
The neighbour cut-off plus skin is more than half of a periodic box's extent.

Periodic pairs are found by the minimum image convention, which is only correct when the
interaction reach (cut-off + skin, also the ghost layer's width) is at most half the box:
beyond that a particle would interact with two images of the same neighbour.

Bad:

    domain box = [0, 4] x [0, 4] x [0, 4] periodic
    neighbours nb of atoms cutoff 2.5 skin 0.3

Fixed: a box of at least 5.6 per side, or a shorter cut-off.
"""


class NegativeDiffusion(Rule):
    code = "S008"
    name = "negative-diffusion"
    severity = ERROR
    template = ("diffusion coefficient {coef} = {value} in ∂{target}/∂t is negative: backward "
                "diffusion is unstable at every time step")
    doc = """\
A diffusion coefficient is negative.

`∂X/∂t = D ∇²X` with `D < 0` is backward diffusion: every short wavelength grows without
bound, at any time step and with any integrator.

Bad:

    param Du: [m^2/s] = -2e-5

Fixed: `param Du: [m^2/s] = 2e-5`.
"""


class NonPositiveTimeStep(Rule):
    code = "S009"
    name = "non-positive-time-step"
    severity = ERROR
    template = "the time step dt = {dt} is not positive"
    doc = """\
The time step of the timeloop is zero or negative.

Bad:

    param dt: [s] = 0

Fixed: `param dt: [s] = 1e-3`.
"""


# --------------------------------------------------------------------------- helpers


def _flatten(e: ir.Expr, op: str) -> list[ir.Expr]:
    """The operands of a left-nested chain of ``op`` (``a b c`` → [a, b, c])."""
    out, stack = [], [e]
    while stack:
        x = stack.pop()
        if isinstance(x, ir.BinOp) and x.op == op:
            stack.append(x.right)
            stack.append(x.left)
        else:
            out.append(x)
    return out


def _terms(e: ir.Expr, sign: float = 1.0):
    """(sign, term) pairs of a sum: ``a - b + c`` → (+a), (-b), (+c)."""
    if isinstance(e, ir.BinOp) and e.op in ("+", "-"):
        yield from _terms(e.left, sign)
        yield from _terms(e.right, sign if e.op == "+" else -sign)
    elif isinstance(e, ir.Unary) and e.op in ("-", "+"):
        yield from _terms(e.operand, -sign if e.op == "-" else sign)
    else:
        yield sign, e


def _replace(e: ir.Expr, target: ir.Expr, by: ir.Expr) -> ir.Expr:
    """A copy of ``e`` with the node ``target`` (by identity) replaced."""
    if e is target:
        return by
    if isinstance(e, ir.BinOp):
        return ir.BinOp(op=e.op, left=_replace(e.left, target, by),
                        right=_replace(e.right, target, by), span=e.span, ann=e.ann)
    if isinstance(e, ir.Unary):
        return ir.Unary(op=e.op, operand=_replace(e.operand, target, by), span=e.span, ann=e.ann)
    if isinstance(e, ir.Call):
        return ir.Call(func=e.func, args=tuple(_replace(a, target, by) for a in e.args),
                       span=e.span, ann=e.ann)
    return e


def _names(e: ir.Node) -> list[str]:
    seen: list[str] = []
    for n in e.walk():
        if isinstance(n, ir.Name) and n.id not in seen:
            seen.append(n.id)
    return seen


def _param_values(sc: Scene, e: ir.Node, skip=()) -> dict[str, float]:
    """The scalar params an expression reads, with their values (for messages)."""
    out = {}
    for name in _names(e):
        v = sc.params.get(name)
        if name not in skip and isinstance(v, float):
            out[name] = v
    return out


def _force_inputs(lp, force: str) -> ir.Node:
    """The expressions the force on p depends on (its assignments, the lets they read,
    the tests around them), gathered under one node for name collection."""
    exprs: list[ir.Expr] = []

    def visit(stmts, conds):
        for st in stmts:
            if isinstance(st, ir.If):
                visit(st.body, conds + [st.cond])
                visit(st.orelse, conds + [st.cond])
            elif (isinstance(st, ir.Assign) and isinstance(st.target, ir.Attr)
                  and st.target.attr == force):
                exprs.append(st.value)
                exprs.extend(conds)

    visit(lp.loop.body, [])
    seen: set[str] = set()
    todo = [n.id for e in exprs for n in e.walk() if isinstance(n, ir.Name)]
    while todo:
        name = todo.pop()
        if name in seen or name not in lp.lets:
            continue
        seen.add(name)
        exprs.append(lp.lets[name])
        todo.extend(n.id for n in lp.lets[name].walk() if isinstance(n, ir.Name))
    return ir.Call(func="inputs", args=tuple(exprs))


def _span_line(n: ir.Node) -> int:
    return n.span.line if n.span is not ir.NOSPAN else 0


class _Loop:
    """What a neighbour loop binds: its variables, its lets, its list."""

    def __init__(self, outer: ir.Foreach | None, loop: ir.Foreach, program: ir.Program):
        self.loop = loop
        self.p = loop.neighbours_of or ""
        self.q = loop.var
        self.lets: dict[str, ir.Expr] = {}
        self.outer = outer
        for st in _statements(loop.body):
            if isinstance(st, ir.Let):
                self.lets.setdefault(st.name, st.value)
        self.set = outer.set if outer is not None and outer.var == self.p else None
        nlists = program.of(ir.Neighbours)
        self.nlist = next((n for n in nlists if n.name == loop.nlist), None)
        if self.nlist is None:
            cands = [n for n in nlists if self.set is None or (n.sets and n.sets[0] == self.set)]
            self.nlist = cands[0] if len(cands) == 1 else None
        if self.set is None and self.nlist is not None and self.nlist.sets:
            self.set = self.nlist.sets[0]

    def resolve(self, e: ir.Expr, depth: int = 0) -> ir.Expr:
        """Follow a local name to its definition (a few levels)."""
        while isinstance(e, ir.Name) and e.id in self.lets and depth < 8:
            e = self.lets[e.id]
            depth += 1
        return e

    def is_separation(self, e: ir.Expr) -> bool:
        """``p.pos - q.pos`` (either order), directly or through a local."""
        e = self.resolve(e)
        if isinstance(e, ir.BinOp) and e.op == "-":
            a, b = e.left, e.right
            if (isinstance(a, ir.Attr) and isinstance(b, ir.Attr) and a.attr == b.attr == "pos"
                    and isinstance(a.value, ir.Name) and isinstance(b.value, ir.Name)):
                return {a.value.id, b.value.id} == {self.p, self.q}
        return False

    def distance_power(self, e: ir.Expr) -> int | None:
        """1 if ``e`` is the pair distance, 2 if its square, else None."""
        e = self.resolve(e)
        if isinstance(e, ir.Call):
            if e.func == "norm" and len(e.args) == 1 and self.is_separation(e.args[0]):
                return 1
            if e.func == "sqrt" and len(e.args) == 1 and self.distance_power(e.args[0]) == 2:
                return 1
            if e.func == "dot" and len(e.args) == 2 and all(map(self.is_separation, e.args)):
                return 2
        if isinstance(e, ir.BinOp):
            if e.op == "·" and self.is_separation(e.left) and self.is_separation(e.right):
                return 2
            if (e.op == "^" and isinstance(e.right, ir.Num) and e.right.value == 2
                    and self.distance_power(e.left) == 1):
                return 2
        return None

    def overlap_contact(self, e: ir.Expr) -> ir.Expr | None:
        """For an overlap ``A - r`` (r the distance), the contact distance A."""
        e = self.resolve(e)
        if isinstance(e, ir.BinOp) and e.op == "-" and self.distance_power(e.right) == 1:
            return e.left
        return None

    def is_normal(self, e: ir.Expr) -> bool:
        e = self.resolve(e)
        if isinstance(e, ir.BinOp) and e.op == "/":
            return self.is_separation(e.left) and self.distance_power(e.right) == 1
        if isinstance(e, ir.Call) and e.func == "normalize" and len(e.args) == 1:
            return self.is_separation(e.args[0])
        return False


def _statements(stmts):
    """Every statement in a block, nested blocks included (not nested loops' bodies)."""
    for st in stmts:
        yield st
        if isinstance(st, ir.If):
            yield from _statements(st.body)
            yield from _statements(st.orelse)


# statements that hold no other statement (the walks for loops need not visit them)
_SIMPLE = frozenset((ir.Let, ir.Assign, ir.Equation, ir.Print, ir.Output))


def _sub_statements(n: ir.Node):
    """The statements directly inside ``n``, in source order (the children of ``n`` that
    are statements, without building the others)."""
    c = type(n)
    if c is ir.If:
        return n.body + n.orelse
    if c is ir.Foreach or c is ir.Every or c is ir.Integrate or c is ir.Init or c is ir.Timeloop:
        return n.body
    if c is ir.Let or c is ir.Assign or c is ir.Equation or c is ir.Print or c is ir.Output:
        return ()
    return [x for x in n.children() if isinstance(x, (ir.Stmt, ir.Decl))]


def _neighbour_loops(program: ir.Program) -> list[_Loop]:
    out = []
    for t in program.of(ir.Timeloop):
        stack: list[tuple[ir.Node, ir.Foreach | None]] = [(t, None)]
        while stack:
            node, outer = stack.pop()
            for c in _sub_statements(node):
                if type(c) in _SIMPLE:
                    continue  # (most statements: holds no loop)
                if isinstance(c, ir.Foreach) and c.neighbours_of:
                    out.append(_Loop(outer, c, program))
                    stack.append((c, outer))
                elif isinstance(c, ir.Foreach):
                    stack.append((c, c))
                elif isinstance(c, (ir.Stmt, ir.Decl)):
                    stack.append((c, outer))
    return out


def _integrators(program: ir.Program) -> list[ir.Integrate]:
    """Every integrator block, in source order. Only statements can hold one, so the walk
    does not descend into expressions (nine tenths of the nodes)."""
    out = []
    for t in program.of(ir.Timeloop):
        stack: list[ir.Node] = [t]
        while stack:
            n = stack.pop()
            if isinstance(n, ir.Integrate):
                out.append(n)
            stack.extend(reversed([c for c in _sub_statements(n)
                                   if type(c) not in _SIMPLE and isinstance(c, ir.Stmt)]))
    return out


# --------------------------------------------------------------------------- the pass


class Stability(Pass):
    name = "stability"
    requires = ("units",)
    provides = "ctx.facts['stability']: every time-step and neighbour limit with its values"

    def apply(self, ctx: Context) -> None:
        with no_gc():  # collections would walk the whole IR many times over
            self._apply(ctx)

    def _apply(self, ctx: Context) -> None:
        facts = {"limits": []}
        ctx.facts["stability"] = facts
        program = ctx.program
        if program is None:
            return
        try:
            sc = evaluate(ctx)
        except Exception:  # noqa: BLE001 - never crash on a half-written program
            return
        facts["dt"] = sc.dt
        _SOURCE_LINES.set(_Lines(ctx.source))
        run = _Checker(ctx, sc, facts["limits"])
        loops = program.of(ir.Timeloop)
        if loops and sc.dt is not None and sc.dt <= 0:
            ctx.report(NonPositiveTimeStep(
                loops[0].dt.span, dt=f"{_g(sc.dt)}{sc.unit('time')}", data={"dt_si": sc.dt}))
            return
        for check in (run.diffusion, run.dem, run.pair, run.lists):
            try:
                check()
            except _EVAL_ERRORS:  # a scene value we cannot compute: no finding
                continue
            except Exception:  # noqa: BLE001 - a half-typed file in the editor must not
                continue  # crash the pipeline; the tests assert the facts of each check


class _Checker:
    def __init__(self, ctx: Context, sc: Scene, limits: list):
        self.ctx, self.sc, self.limits = ctx, sc, limits
        self.program = ctx.program
        self.loops = _neighbour_loops(self.program)
        self.dem_loops: set[int] = set()

    def dt_fix(self, limit_si: float) -> tuple[Fix, ...]:
        """An (unsafe: it changes the physics) fix setting the time step's literal to the
        limit rounded down to two significant figures, in the literal's own unit."""
        sc = self.sc
        loops = self.program.of(ir.Timeloop)
        if not loops or not sc.dt or limit_si <= 0:
            return ()
        lit = loops[0].dt
        if isinstance(lit, ir.Name):
            node = sc._param_nodes.get(lit.id)
            lit = node.value if node is not None else None
        if not isinstance(lit, ir.Num) or not lit.value or lit.span is ir.NOSPAN:
            return ()
        lines = _SOURCE_LINES.get()
        sp = lit.span
        if sp.line != sp.end_line or sp.line > len(lines):
            return ()
        text = lines[sp.line - 1][sp.col - 1: sp.end_col - 1]
        m = re.match(r"\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?", text)
        if m is None:
            return ()
        factor = sc.dt / float(lit.value)  # SI per unit of the literal as written
        new = _floor_2(limit_si / factor)
        return (Fix(f"set the time step to {new} (below the limit)",
                    (TextEdit(sp, new + text[m.end():]),), safe=False),)

    def record(self, **kw) -> dict:
        kw.setdefault("dt", self.sc.dt)
        kw["ok"] = kw.get("limit") is None or self.sc.dt is None or self.sc.dt <= kw["limit"]
        self.limits.append(kw)
        return kw

    # diffusion -------------------------------------------------------------
    def diffusion(self) -> None:
        sc = self.sc
        dt = sc.dt
        for blk in _integrators(self.program):
            s = sc.sets.get(blk.set)
            for eq in blk.body:
                if not isinstance(eq, ir.Equation):
                    continue
                coeffs = []  # (name shown, D, term)
                lap_of = {}
                for sign, term in _terms(eq.rhs):
                    laps = [n for n in term.walk() if isinstance(n, ir.Diff) and n.op == "lap"]
                    if len(laps) != 1 or not _in_product(term, laps[0]):
                        continue
                    coef = _replace(term, laps[0], ir.Num(value=1))
                    if s is not None and any(n in s.props for n in _names(coef)):
                        continue  # a property in the coefficient: nonlinear, no constant D
                    try:
                        D = sc.value(coef)
                    except _EVAL_ERRORS:
                        continue  # a coefficient that depends on the state (nonlinear)
                    if isinstance(D, tuple):
                        continue
                    label = _coef_label(term, laps[0])
                    coeffs.append((label, sign * float(D), term))
                    lap_of[id(term)] = laps[0]
                if not coeffs:
                    continue
                for label, D, term in coeffs:
                    if D < 0:
                        self.ctx.report(NegativeDiffusion(
                            term.span, coef=label, value=f"{_g(D)}{sc.unit('diffusivity')}",
                            target=eq.target, data={"D_si": D}))
                D = sum(c[1] for c in coeffs)
                if D <= 0:
                    continue
                label = " + ".join(c[0] for c in coeffs)
                if len(coeffs) > 1:
                    label = f"({label})"
                values = {c[0]: c[1] for c in coeffs}
                where = coeffs[0][2]
                if s is None or not s.spacing or s.dim is None:
                    continue
                hs = s.spacing[: s.dim]
                d = s.dim
                base = 1.0 / (2.0 * D * sum(1.0 / h**2 for h in hs))  # = h²/(2·d·D)
                iso = max(hs) - min(hs) <= 1e-12 * max(hs)
                h_text = (f"h = {_g(hs[0])}{sc.unit('length')}" if iso else
                          "h = (" + ", ".join(_g(h) for h in hs) + f"){sc.unit('length')}")
                shown = (f"{h_text}, d = {d}, "
                         + ", ".join(f"{k} = {_g(v)}{sc.unit('diffusivity')}" for k, v in values.items()))
                formula_core = (f"h²/(2·d·{label})" if iso else f"1/(2·{label}·Σ 1/h_i²)")
                if blk.method in REAL_AXIS_INTERVAL:
                    c = REAL_AXIS_INTERVAL[blk.method] / 2.0
                    c_text = "" if blk.method == "euler" else "2.785/2 · "
                    limit = c * base
                    formula = c_text + formula_core
                    fact = self.record(check="diffusion", rule="S001", method=blk.method,
                                       equation=eq.target, set=blk.set, formula=formula,
                                       values={"h": hs[0] if iso else hs, "d": d, **values},
                                       limit=limit, line=_span_line(eq),
                                       text=f"{blk.method} diffusion of ∂{eq.target}/∂t: dt ≤ "
                                       f"{_g(limit)}{sc.unit('time')} = {formula} with {shown}")
                    if dt is not None and not fact["ok"]:
                        self.ctx.report(DiffusionStepTooLarge(
                            where.span, fixes=self.dt_fix(limit),
                            dt=f"{_g(dt)}{sc.unit('time')}", method=blk.method,
                            limit=f"{_g(limit)}{sc.unit('time')}", formula=formula,
                            target=eq.target, values=shown,
                            data={"limit_si": limit, "dt_si": dt}))
                else:
                    euler_limit = base
                    self.record(check="diffusion", rule="S002", method=blk.method,
                                equation=eq.target, set=blk.set, formula=None,
                                values={"h": hs[0] if iso else hs, "d": d, **values},
                                limit=None, euler_limit=euler_limit, line=_span_line(eq),
                                text=f"{blk.method} diffusion of ∂{eq.target}/∂t: no stability "
                                f"limit (not a method for diffusion; euler: dt ≤ "
                                f"{_g(euler_limit)}{sc.unit('time')})")
                    self.ctx.report(IntegratorNotForDiffusion(
                        where.span, method=blk.method,
                        term=f"{label} ∇²{_src(lap_of[id(where)].operand)}", target=eq.target,
                        formula=formula_core, limit=f"{_g(euler_limit)}{sc.unit('time')}",
                        values=shown, data={"euler_limit_si": euler_limit}))

    # DEM -------------------------------------------------------------------
    def dem(self) -> None:
        sc = self.sc
        for lp in self.loops:
            springs = []
            for st in _statements(lp.loop.body):
                if isinstance(st, (ir.Let, ir.Assign)):
                    springs.extend(_find_springs(lp, sc, st.value, []))
            if not springs:
                continue
            self.dem_loops.add(id(lp.loop))
            # springs acting together add up (the same law: linear, or Hertz of one c);
            # the laws are recorded each and the shortest collision time is reported
            laws: dict = {}
            for sp in springs:
                key = None if sp["hertz"] is None else round(sp["hertz"][1], 12)
                if key in laws:
                    law = laws[key]
                    law["k"] += sp["k"]
                    law["label"] = f"{law['label']} + {sp['label']}"
                else:
                    laws[key] = dict(sp)
            found = [f for f in (self._collision(lp, sp) for sp in laws.values()) if f is not None]
            bad = [f for f in found if f[0]["limit"] is not None and not f[0]["ok"]]
            if bad:
                fact, node, collision = min(bad, key=lambda f: f[0]["limit"])
                self.ctx.report(CollisionStepTooLarge(
                    node.span, fixes=self.dt_fix(fact["limit"]), dt=f"{_g(sc.dt)}{sc.unit('time')}", steps=DEM_STEPS_PER_COLLISION,
                    limit=f"{_g(fact['limit'])}{sc.unit('time')}", collision=collision,
                    data={"limit_si": fact["limit"], "dt_si": sc.dt, "t_c_si": fact["t_c"]}))

    def _collision(self, lp: _Loop, spring: dict):
        """Record the collision time of one spring: (fact, node, message) or None."""
        sc = self.sc
        kn_label, kn = spring["label"], spring["k"]
        if kn <= 0:
            return None
        mass = self._mass(lp)
        if mass is None:
            return None
        m_label, m_eff, m_text = mass
        values = {kn_label: kn, m_label: m_eff}
        k_in = f"({kn_label})" if " " in kn_label else kn_label  # as a formula's operand
        if spring["hertz"] is None:
            t_c = math.pi / math.sqrt(kn / m_eff)
            formula = f"t_c = π/sqrt({k_in}/{m_label})"
            how = (f"t_c = π/sqrt({k_in}/{m_label}) = {_g(t_c)}{sc.unit('time')} with "
                   f"{kn_label} = {_g(kn)}{sc.unit('stiffness')}, {m_text}")
        else:
            c_label, c = spring["hertz"]
            speed = self._impact_speed(lp)
            if speed is None:
                self.record(check="collision", rule="S003", method="hertz", formula=None,
                            values=values, limit=None, line=_span_line(spring["node"]),
                            note="no reference impact speed (no gravity, no initial velocity)",
                            text="Hertzian contact: no reference impact speed (no gravity, no "
                            "initial velocity), no collision time")
                return None
            v, v_text, v_values = speed
            K = kn / math.sqrt(c)
            # F = K δ^(3/2): energy ½ m v² = (2/5) K δmax^(5/2); the duration is
            # 2 δmax / v · ∫₀¹ dx/sqrt(1 - x^(5/2)) = 2.9432 δmax / v
            delta_max = (5.0 * m_eff * v * v / (4.0 * K)) ** 0.4
            t_c = HERTZ_DURATION * delta_max / v
            values.update({c_label: c, "v": v, "delta_max": delta_max, **v_values})
            formula = f"t_c = 2.943·δmax/v, δmax = (5·{m_label}·v²/(4·{k_in}/sqrt({c_label})))^(2/5)"
            how = (f"Hertzian t_c = 2.943·δmax/v = {_g(t_c)}{sc.unit('time')} with "
                   f"δmax = (5·{m_label}·v²/(4·{k_in}/sqrt({c_label})))^(2/5) = "
                   f"{_g(delta_max)}{sc.unit('length')}, {kn_label} = {_g(kn)}"
                   f"{sc.unit('stiffness')}, {c_label} = {_g(c)}{sc.unit('length')}, {m_text}, "
                   f"reference impact speed {v_text}")
        limit = t_c / DEM_STEPS_PER_COLLISION
        fact = self.record(check="collision", rule="S003",
                           method="linear" if spring["hertz"] is None else "hertz",
                           formula=formula + f"; dt ≤ t_c/{DEM_STEPS_PER_COLLISION}",
                           values=values, t_c=t_c, limit=limit, line=_span_line(spring["node"]),
                           text=f"DEM contact: dt ≤ t_c/{DEM_STEPS_PER_COLLISION} = "
                           f"{_g(limit)}{sc.unit('time')}, {how}")
        return fact, spring["node"], how

    def _force_props(self, lp: _Loop) -> list[str]:
        out = []
        for st in _statements(lp.loop.body):
            if (isinstance(st, ir.Assign) and st.op in ("+=", "-=") and isinstance(st.target, ir.Attr)
                    and isinstance(st.target.value, ir.Name) and st.target.value.id == lp.p):
                if st.target.attr not in out:
                    out.append(st.target.attr)
        return out

    def _particle_mass(self, lp: _Loop) -> tuple[str, float, str] | None:
        """(label, m, force property) from ``∂v/∂t = F/m`` of the loop's set."""
        sc = self.sc
        forces = self._force_props(lp)
        blocks = [b for b in _integrators(self.program) if b.set == lp.set]
        for blk in blocks:
            eqs = [e for e in blk.body if isinstance(e, ir.Equation)]
            vel = [e.rhs.id for e in eqs if e.target == "pos" and isinstance(e.rhs, ir.Name)]
            for eq in eqs:
                if vel and eq.target not in vel:
                    continue
                used = [f for f in forces if f in _names(eq.rhs)]
                if not used:
                    continue
                F = used[0]
                s = sc.sets.get(lp.set)
                d = (s.dim if s else None) or 3
                env = {n: (0.0,) * d for n in _names(eq.rhs)
                       if n not in sc.params and s and n in s.props and s.props[n].kind == ir.VECTOR}
                env[F] = (1.0,) + (0.0,) * (d - 1)
                try:
                    a = sc.value(eq.rhs, env)
                except _EVAL_ERRORS:
                    continue
                a = a[0] if isinstance(a, tuple) else a
                if a <= 0:
                    continue
                m = 1.0 / a
                label = _mass_label(eq.rhs, F)
                return label, m, F
        return None

    def _mass(self, lp: _Loop) -> tuple[str, float, str] | None:
        """(label, m_eff, text): a meff-like param read in the loop, else m/2."""
        sc = self.sc
        for name in _names(lp.loop):
            key = name.lower().replace("_", "")
            if key in ("meff", "mstar", "mred", "μeff", "mueff") and isinstance(sc.params.get(name), float):
                v = sc.params[name]
                return name, v, f"{name} = {_g(v)}{sc.unit('mass')}"
        pm = self._particle_mass(lp)
        if pm is None:
            return None
        label, m, _ = pm
        return "m_eff", m / 2, (f"m_eff = {label}/2 = {_g(m / 2)}{sc.unit('mass')} "
                                f"(two equal grains, {label} = {_g(m)}{sc.unit('mass')})")

    def _impact_speed(self, lp: _Loop):
        """The free-fall speed sqrt(2 g H) over the domain height, else the largest initial
        speed of the set."""
        sc = self.sc
        s = sc.sets.get(lp.set or "")
        dom = sc.domains.get(s.domain) if s else None
        g_name, g = self._gravity(lp)
        if g is not None and dom is not None:
            comps = g if isinstance(g, tuple) else (0.0,) * (dom.dim - 1) + (g,)
            gmag = math.sqrt(sum(x * x for x in comps))
            axis = max(range(min(len(comps), dom.dim)), key=lambda i: abs(comps[i]))
            H = dom.extents[axis]
            if gmag > 0 and H > 0:
                v = math.sqrt(2 * gmag * H)
                ax = "xyz"[axis] if axis < 3 else str(axis)
                return v, (f"v = sqrt(2·|{g_name}|·H) = {_g(v)}{sc.unit('speed')} (free fall over "
                           f"the domain height H = {_g(H)}{sc.unit('length')} along {ax}, "
                           f"|{g_name}| = {_g(gmag)}{sc.unit('acceleration')})"), {"g": gmag, "H": H}
        if s is not None:
            for vname in ("v", "vel", "velocity"):
                p = s.props.get(vname)
                if p is not None and isinstance(p.range, tuple) and all(r.bounded for r in p.range):
                    v = math.sqrt(sum(max(r.lo * r.lo, r.hi * r.hi) for r in p.range))
                    if v > 0:
                        return v, f"v = {_g(v)}{sc.unit('speed')} (the largest initial speed)", {}
        return None

    def _gravity(self, lp: _Loop):
        """A vector param added to the force outside the neighbour loop (``p.F = m g``), or
        a param named g / gravity."""
        sc = self.sc
        forces = self._force_props(lp)
        if lp.outer is not None:
            for st in _statements(lp.outer.body):
                if (isinstance(st, ir.Assign) and isinstance(st.target, ir.Attr)
                        and st.target.attr in forces):
                    for name in _names(st.value):
                        v = sc.params.get(name)
                        if isinstance(v, tuple):
                            return name, v
        for name in ("g", "gravity", "grav"):
            if name in sc.params:
                return name, sc.params[name]
        return None, None

    # pair potentials ----------------------------------------------------------
    def pair(self) -> None:
        sc = self.sc
        for lp in self.loops:
            if id(lp.loop) in self.dem_loops or lp.nlist is None:
                continue
            nb = sc.neighbours.get(lp.nlist.name)
            s = sc.sets.get(lp.set or "")
            if nb is None or s is None or not nb.cutoff or s.dim is None:
                continue
            pm = self._particle_mass(lp)
            if pm is None:
                continue
            m_label, m, F = pm
            force = _PairForce(sc, lp, s, F)
            reach = nb.cutoff + (nb.skin or 0.0)
            r_min = force.minimum(reach)
            if r_min is None:
                continue
            hstep = 1e-4 * r_min
            k = -(force(r_min + hstep) - force(r_min - hstep)) / (2 * hstep)
            if not k > 0:
                continue
            period = 2 * math.pi * math.sqrt(m / k)
            limit = period / PAIR_STEPS_PER_PERIOD
            used = _param_values(sc, _force_inputs(lp, F))
            used.setdefault(m_label, m)
            fact = self.record(check="pair", rule="S004", method="potential minimum",
                               formula=f"2π·sqrt({m_label}/k)/{PAIR_STEPS_PER_PERIOD}, "
                               "k = -dF/dr at r_min", values={"r_min": r_min, "k": k, **used},
                               period=period, limit=limit, line=_span_line(lp.loop),
                               text=f"pair force: dt ≤ period/{PAIR_STEPS_PER_PERIOD} = "
                               f"{_g(limit)}{sc.unit('time')}, period 2π·sqrt({m_label}/k) = "
                               f"{_g(period)}{sc.unit('time')} at the potential minimum r_min = "
                               f"{_g(r_min)}{sc.unit('length')}, k = {_g(k)}{sc.unit('stiffness')}")
            if sc.dt is not None and not fact["ok"]:
                vals = ", ".join(f"{n} = {_g(v)}" for n, v in used.items())
                self.ctx.report(PairStepTooLarge(
                    lp.loop.span, fixes=self.dt_fix(limit), dt=f"{_g(sc.dt)}{sc.unit('time')}",
                    steps=PAIR_STEPS_PER_PERIOD,
                    limit=f"{_g(limit)}{sc.unit('time')}", r_min=f"{_g(r_min)}{sc.unit('length')}",
                    k=f"{_g(k)}{sc.unit('stiffness')}", mass=m_label,
                    period=f"{_g(period)}{sc.unit('time')}", values=vals,
                    data={"limit_si": limit, "dt_si": sc.dt, "period_si": period}))

    # neighbour lists --------------------------------------------------------------
    def lists(self) -> None:
        sc = self.sc
        for decl in self.program.of(ir.Neighbours):
            nb = sc.neighbours.get(decl.name)
            if nb is None or nb.cutoff is None:
                continue
            L = sc.unit("length")
            if nb.skin is None or nb.skin == 0:
                what = "no skin" if decl.skin is None else "a skin of zero"
                self.ctx.report(ZeroSkin(
                    decl.skin.span if decl.skin is not None else decl.span, nlist=decl.name,
                    cutoff=f"{_g(nb.cutoff)}{L}", what=what))
            s = sc.sets.get(nb.sets[0]) if nb.sets else None
            dom = sc.domains.get(s.domain) if s else None
            if dom is not None and dom.periodic_axes:
                # the shortest periodic extent is the binding one
                width = nb.cutoff + (nb.skin or 0.0)
                axis = min(dom.periodic_axes, key=lambda i: dom.extents[i])
                ext = dom.extents[axis]
                ok = width <= ext / 2 * (1 + 1e-12)
                self.record(check="ghost", rule="S007", method="minimum image",
                            formula="cutoff + skin ≤ L/2", values={
                                "cutoff": nb.cutoff, "skin": nb.skin or 0.0, "L": ext},
                            limit=ext / 2, dt=None, width=width, line=_span_line(decl),
                            text=f"ghosts of {decl.name}: cut-off + skin = {_g(width)}{L} "
                            f"{'≤' if ok else '>'} L/2 = {_g(ext / 2)}{L}")
                self.limits[-1]["ok"] = ok
                if not ok:
                    where = decl.cutoff.span
                    if decl.skin is not None and decl.skin.span is not ir.NOSPAN:
                        where = where.cover(decl.skin.span)
                    ax = "xyz"[axis] if axis < 3 else str(axis)
                    self.ctx.report(GhostWiderThanHalfBox(
                        where, cutoff=_g(nb.cutoff), skin=_g(nb.skin or 0.0),
                        width=f"{_g(width)}{L}", nlist=decl.name, axis=ax, domain=dom.name,
                        extent=_g(ext), half=f"{_g(ext / 2)}{L}",
                        data={"width_si": width, "limit_si": ext / 2}))
        for lp in self.loops:
            if lp.nlist is None:
                continue
            nb = sc.neighbours.get(lp.nlist.name)
            if nb is None or nb.cutoff is None:
                continue
            for test, reach, text in _interaction_ranges(lp, sc):
                ok = reach <= nb.cutoff * (1 + 1e-9)
                self.record(check="cutoff", rule="S005", method="interaction range",
                            formula="range ≤ cutoff", values={"range": reach, "cutoff": nb.cutoff},
                            limit=nb.cutoff, dt=None, line=_span_line(test),
                            text=f"interaction range {_g(reach)}{sc.unit('length')} ({text}) "
                            f"{'≤' if ok else '>'} cut-off {_g(nb.cutoff)}{sc.unit('length')} of "
                            f"{lp.nlist.name}")
                self.limits[-1]["ok"] = ok
                if not self.limits[-1]["ok"]:
                    L = sc.unit("length")
                    self.ctx.report(CutoffBelowInteractionRange(
                        test.span, reach=f"{_g(reach)}{L}", test=text, nlist=lp.nlist.name,
                        cutoff=f"{_g(nb.cutoff)}{L}",
                        data={"range_si": reach, "cutoff_si": nb.cutoff}))


HERTZ_DURATION = 2 * math.sqrt(math.pi) * math.gamma(1.4) / math.gamma(0.9)  # 2.9432


def _in_product(term: ir.Expr, target: ir.Expr) -> bool:
    """Whether ``target`` is a factor of ``term`` (through *, the numerator of /, unary -)."""
    e = term
    while e is not target:
        if isinstance(e, ir.BinOp) and e.op == "*":
            e = e.left if any(n is target for n in e.left.walk()) else e.right
        elif isinstance(e, ir.BinOp) and e.op == "/":
            if not any(n is target for n in e.left.walk()):
                return False
            e = e.left
        elif isinstance(e, ir.Unary) and e.op in ("-", "+"):
            e = e.operand
        else:
            return False
    return True


def _coef_label(term: ir.Expr, lap: ir.Diff) -> str:
    factors = [f for f in _flatten(term, "*") if f is not lap]
    if len(factors) == 1 and isinstance(factors[0], ir.Name):
        return factors[0].id
    text = _src(term).replace(_src(lap), "").strip() if lap.span is not ir.NOSPAN else ""
    return text or _src(_replace(term, lap, ir.Num(value=1)))


def _mass_label(rhs: ir.Expr, force: str) -> str:
    if isinstance(rhs, ir.BinOp) and rhs.op == "/" and isinstance(rhs.right, ir.Name):
        return rhs.right.id
    return "m"


def _hertz_factor(lp: _Loop, sc: Scene, e: ir.Expr, delta: ir.Expr):
    """For ``sqrt(δ/c)`` (or ``sqrt(δ)``, ``(δ/c)^(1/2)``) of the overlap ``delta``:
    (label of c, c)."""
    e = lp.resolve(e)
    arg = None
    if isinstance(e, ir.Call) and e.func == "sqrt" and len(e.args) == 1:
        arg = e.args[0]
    elif isinstance(e, ir.BinOp) and e.op == "^":
        try:
            if sc.value(e.right) == 0.5:
                arg = e.left
        except _EVAL_ERRORS:
            pass
    if arg is None:
        return None
    overlap = lp.resolve(delta)  # IR nodes compare by content, so δ and 2 R - r match

    def is_overlap(x: ir.Expr) -> bool:
        return lp.resolve(x) == overlap

    if is_overlap(arg):
        return "1", 1.0
    arg = lp.resolve(arg)
    if isinstance(arg, ir.BinOp) and arg.op == "/" and is_overlap(arg.left):
        try:
            c = sc.value(arg.right)
        except _EVAL_ERRORS:
            return None
        if isinstance(c, float) and c > 0:
            return _src(arg.right), c
    return None


def _product(e: ir.Expr, power: int = 1) -> list[tuple[ir.Expr, int]]:
    """The factors of a product with their powers ±1: ``k δ rij / r`` → k, δ, rij, r⁻¹."""
    if isinstance(e, ir.BinOp) and e.op == "*":
        return _product(e.left, power) + _product(e.right, power)
    if isinstance(e, ir.BinOp) and e.op == "/":
        return _product(e.left, power) + _product(e.right, -power)
    return [(e, power)]


def _find_springs(lp: _Loop, sc: Scene, e: ir.Expr, context: list) -> list[dict]:
    """Normal springs ``kn δ n`` in ``e``: a product of the overlap δ (a local or
    ``2 R - r`` written out), param factors, optionally the normal (``n``, ``rij / r``,
    ``normalize(rij)``) and a Hertz factor ``sqrt(δ/c)``; ``context`` holds the factors
    (with powers) multiplying ``e`` from outside."""
    if isinstance(e, ir.BinOp) and e.op in ("+", "-"):
        return _find_springs(lp, sc, e.left, context) + _find_springs(lp, sc, e.right, context)
    if isinstance(e, ir.Unary) and e.op in ("-", "+"):
        return _find_springs(lp, sc, e.operand, context)
    if not (isinstance(e, ir.BinOp) and e.op in ("*", "/")):
        return []
    factors = _product(e)
    deltas = [f for f, pw in factors if pw == 1 and lp.overlap_contact(f) is not None]
    if len(deltas) == 1:
        delta = deltas[0]
        rest = [(f, pw) for f, pw in factors if f is not delta] + list(context)
        # the separation over the distance is the normal
        seps = [i for i, (f, pw) in enumerate(rest) if pw == 1 and lp.is_separation(f)]
        dists = [i for i, (f, pw) in enumerate(rest) if pw == -1 and lp.distance_power(f) == 1]
        drop = set(seps[:1] + dists[:1]) if seps and dists else set()
        k, labels, hertz = 1.0, [], None
        for i, (f, pw) in enumerate(rest):
            if i in drop:
                continue
            if pw == 1 and hertz is None:
                hz = _hertz_factor(lp, sc, f, delta)
                if hz is not None:
                    hertz = hz
                    continue
            if pw == 1 and lp.is_normal(f):
                continue
            try:
                v = sc.value(f)
            except _EVAL_ERRORS:
                return []
            if isinstance(v, tuple) or v == 0:
                return []
            k *= v**pw
            labels.append(_src(f) if pw == 1 else f"/{_src(f)}")
        if labels:
            return [{"k": k, "label": " ".join(labels).replace(" /", "/"), "hertz": hertz,
                     "node": e}]
        return []
    out = []
    for f, pw in factors:
        if pw == 1 and isinstance(f, ir.BinOp) and f.op in ("+", "-", "*", "/"):
            others = [(g, q) for g, q in factors if g is not f]
            out.extend(_find_springs(lp, sc, f, list(context) + others))
    return out


def _interaction_ranges(lp: _Loop, sc: Scene):
    """(test, range, text) for each ``if`` of the loop that limits the pair distance."""
    for st in _statements(lp.loop.body):
        if not isinstance(st, ir.If):
            continue
        c = st.cond
        if not (isinstance(c, ir.BinOp) and c.op in ("<", "<=", ">", ">=")):
            continue
        small, big = (c.left, c.right) if c.op in ("<", "<=") else (c.right, c.left)
        power = lp.distance_power(small)
        try:
            if power in (1, 2):
                bound = sc.value(big)
                if isinstance(bound, float) and bound > 0:
                    yield c, bound ** (1.0 / power), f"`{_src(c)}`"
                continue
            contact = lp.overlap_contact(big)  # `δ > 0` with δ = A - r
            if contact is not None and isinstance(small, ir.Num) and small.value == 0:
                A = sc.value(contact)
                if isinstance(A, float):
                    yield c, A, f"the overlap {_src(big)} = {_src(contact)} - r > 0"
        except _EVAL_ERRORS:
            continue


# The lines of the file being checked, for quoting expressions as written (a context
# variable, so that two checks running in one process never see each other's text).
_SOURCE_LINES: contextvars.ContextVar = contextvars.ContextVar("stability_source", default=[])


class _Lines:
    """``source.splitlines()``, split when first asked for (most checks quote nothing)."""

    __slots__ = ("source", "lines")

    def __init__(self, source: str):
        self.source, self.lines = source, None

    def _split(self) -> list[str]:
        if self.lines is None:
            self.lines = self.source.splitlines()
        return self.lines

    def __len__(self) -> int:
        return len(self._split())

    def __getitem__(self, i):
        return self._split()[i]


def _src(e: ir.Expr) -> str:
    """The source text of a node as written, or a rendering of it without a span."""
    sp = e.span
    lines = _SOURCE_LINES.get()
    if sp is not ir.NOSPAN and sp.line and sp.line == sp.end_line and sp.line <= len(lines):
        text = lines[sp.line - 1][sp.col - 1: sp.end_col - 1]
        if text.strip():
            return _strip_parens(text.strip())
    return _strip_parens(ir_text(e))


def _strip_parens(t: str) -> str:
    """``(2 R)`` → ``2 R``, but ``(a) + (b)`` stays."""
    while t.startswith("(") and t.endswith(")"):
        depth = 0
        for i, ch in enumerate(t):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0 and i < len(t) - 1:
                return t
        t = t[1:-1].strip()
    return t


class _PairForce:
    """The x component of the force a neighbour loop puts on p from q at distance r
    (q at the origin, p at (r, 0, 0), both at rest), evaluated from the loop's body."""

    def __init__(self, sc: Scene, lp: _Loop, s, force: str):
        self.sc, self.lp, self.force = sc, lp, force
        d = s.dim
        self.zero = (0.0,) * d
        base: dict = {}
        for var in (lp.p, lp.q):
            for p in s.props.values():
                base[f"{var}.{p.name}"] = self.zero if p.kind == ir.VECTOR else 0.0
        for c in sc.program.of(ir.Contact):
            if c.nlist == (lp.nlist.name if lp.nlist else None):
                v = sc.try_value(c.init) if c.init is not None else 0.0
                if v is None:
                    v = 0.0
                base[c.name] = (v,) * d if not isinstance(v, tuple) and (
                    c.type is not None and c.type.kind == ir.VECTOR) else v
        self.base = base

    def __call__(self, r: float) -> float:
        env = dict(self.base)
        env[f"{self.lp.p}.pos"] = (r,) + self.zero[1:]
        env[f"{self.lp.q}.pos"] = self.zero
        ev = Evaluator(self.sc, POINT, env)
        ev.exec(self.lp.loop.body)
        f = ev.env.get(f"{self.lp.p}.{self.force}")
        if isinstance(f, tuple):
            return float(f[0])
        raise SceneError("no force")

    def minimum(self, reach: float) -> float | None:
        """The distance where the force turns from repulsive to attractive, if any."""
        n = 120  # a scan fine enough for a well of width ≥ reach/120, then bisection
        prev = None
        for i in range(1, n + 1):
            r = reach * i / n
            try:
                f = self(r)
            except _EVAL_ERRORS:
                prev = None
                continue
            if not math.isfinite(f):
                prev = None
                continue
            if prev is not None and prev[1] > 0 > f:
                lo, hi = prev[0], r
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    if self(mid) > 0:
                        lo = mid
                    else:
                        hi = mid
                return 0.5 * (lo + hi)
            prev = (r, f)
        return None
