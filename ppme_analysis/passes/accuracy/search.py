"""The search: Herbie's loop over a table of candidates.

1. Sample training and test points (uniform over bit patterns, filtered by the
   precondition) and compute their true values once with the oracle: every candidate is
   equivalent to the original, so it shares these true values.
2. Repeat a few times: take the best candidates not yet expanded; localize their error;
   at the worst sites apply every rule (two rounds, the second from the most promising
   results of the first), put the rational skeleton in normal form, and add Taylor series
   around 0 and +-inf; simplify everything; keep the candidates that are best somewhere.
3. Regimes: branch on an input where different candidates win on different intervals.
4. Report on the test points (never used for choosing): bits before and after, the
   static cost, and the Pareto front of (error, cost).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import regimes as regimes_mod
from .cost import static_cost
from .errors import bits
from .expr import at, free_vars, replace_at, size, subterms, to_source
from .localize import local_errors
from .rules import apply_at_root, by_root, load_rules
from .sampling import ranges_from_pre, sample
from .series import rational_forms, series_forms
from .simplify import Simplifier, cancel_rational_parts

# Mean errors closer than this (bits) are the same accuracy: two spellings of one formula
# differ by a rounding here and there, and the cheaper spelling is the better answer.
SAME_BITS = 0.1


@dataclass
class Alt:
    expr: tuple
    bits: float  # mean over the test points
    cost: float
    max_bits: float = 0.0
    ns: float | None = None


@dataclass
class Result:
    original: tuple
    best: tuple
    bits_before: float
    bits_after: float
    cost_before: float
    cost_after: float
    front: list[Alt]
    ranges: dict
    pre: tuple | None
    n_train: int
    n_test: int
    dropped: int
    seconds: float
    max_bits_before: float = 0.0
    max_bits_after: float = 0.0
    ns_before: float | None = None
    ns_after: float | None = None
    notes: list[str] = field(default_factory=list)
    cpu_seconds: float = 0.0

    def to_json(self) -> dict:
        from .sampling import describe_ranges

        d = {
            "expr": to_source(self.original),
            "rewritten": to_source(self.best),
            "bits_before": round(self.bits_before, 3),
            "bits_after": round(self.bits_after, 3),
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
            "front": [{"expr": to_source(a.expr), "bits": round(a.bits, 3), "cost": a.cost}
                      | ({"ns": round(a.ns, 2)} if a.ns is not None else {})
                      for a in self.front],
            "max_bits_before": round(self.max_bits_before, 3),
            "max_bits_after": round(self.max_bits_after, 3),
            "optimized_for": describe_ranges(self.ranges)
            + (f" where {to_source(self.pre)}" if self.pre is not None else ""),
            "samples": {"train": self.n_train, "test": self.n_test,
                        "dropped_invalid": self.dropped},
            "seconds": round(self.seconds, 3),
            "cpu_seconds": round(self.cpu_seconds, 3),
        }
        if self.ns_before is not None:
            d["ns_before"] = round(self.ns_before, 2)
            d["ns_after"] = round(self.ns_after, 2)
        if self.notes:
            d["notes"] = self.notes
        return d


class Search:
    def __init__(self, expr, pre=None, *, seed=0, n_train=256, n_test=1024, iterations=4,
                 time_budget=8.0, rules=None, sites=4, train=None, test=None, ranges=None,
                 regimes=True):
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        self.original = expr
        self.pre = pre
        self.names = free_vars(expr)
        self.ranges = ranges or ranges_from_pre(pre, self.names)
        self.rules = rules if rules is not None else load_rules()
        self.index = by_root(self.rules)
        self.simplify = Simplifier(self.rules)
        self.iterations, self.time_budget, self.n_sites = iterations, time_budget, sites
        self.use_regimes = regimes
        self.train = train if train is not None else sample(expr, pre, n_train, seed,
                                                            ranges=self.ranges)
        self.test = test if test is not None else sample(expr, pre, n_test, seed + 1,
                                                         ranges=self.ranges)
        # the time budget is the search's; sampling (the oracle) is not part of it
        # measured in CPU time: the search does the same work on a loaded machine
        self.t_search = time.process_time()
        self.table: dict[tuple, np.ndarray] = {}
        self.seen: set = set()
        self.expanded: set = set()
        self.max_size = 4 * size(expr) + 30
        self.sympy_seconds = 0.0

    # -------------------------------------------------------------- table

    def errs(self, e) -> np.ndarray:
        return bits(self.train.values(e), self.train.truth)

    def add(self, e) -> np.ndarray | None:
        if e in self.seen or size(e) > self.max_size:
            return self.table.get(e)
        self.seen.add(e)
        if not set(free_vars(e)) <= set(self.names):
            return None
        err = self.errs(e)
        self.table[e] = err
        return err

    def add_simplified(self, e):
        # both spellings stay: an unsimplified one is sometimes the step to a better
        # formula (invcot's accurate form grows out of an unsimplified flip); the cheap
        # spelling survives pruning through the front (prune) and is what gets reported
        self.add(e)
        s = self.simplify(e)
        if s != e:
            self.add(s)

    def mean(self, e) -> float:
        if e not in self.table:  # a pruned or oversized candidate asked for by the end
            self.table[e] = self.errs(e)
        return float(self.table[e].mean())

    def ranked(self):
        return sorted(self.table, key=lambda e: (self.mean(e), static_cost(e)))

    def prune(self, keep_top=12, keep_more=18):
        # Candidates with identical per-point errors are almost always the same formula
        # up to commutation; keep the cheapest of each so the table stays diverse.
        seen_errs = set()
        ranked = []
        for e in sorted(self.table, key=lambda e: (self.mean(e), static_cost(e), size(e))):
            key = self.table[e].tobytes()
            if key in seen_errs and e != self.original:
                continue
            seen_errs.add(key)
            ranked.append(e)
        keep = ranked[:keep_top]
        if len(self.table) > keep_top:
            best_pt = np.min(np.stack([self.table[e] for e in keep]), axis=0)
            for e in ranked[keep_top:]:
                if len(keep) >= keep_top + keep_more:
                    break
                if np.any(self.table[e] < best_pt - 0.5):
                    keep.append(e)
                    best_pt = np.minimum(best_pt, self.table[e])
        # plus the (cost, error) front: the cheapest spelling at each accuracy survives
        # even when a dozen costlier spellings of the same formula beat it by a rounding
        for e in self.front_of(ranked):
            if e not in keep:
                keep.append(e)
        if self.original not in keep:
            keep.append(self.original)
        self.table = {e: self.table[e] for e in keep}

    def front_of(self, cands, tol=SAME_BITS):
        """The training-set Pareto front of ``cands`` by static cost, where a candidate
        must be ``tol`` bits more accurate than every cheaper one to count."""
        out, best = [], float("inf")
        for e in sorted(cands, key=lambda e: (static_cost(e), self.mean(e), size(e))):
            if self.mean(e) < best - tol:
                out.append(e)
                best = self.mean(e)
        return out

    def specialist(self):
        """The unexpanded candidate that is strictly best on the most points: a formula
        right for one regime (the conjugate for b < 0) is worth expanding although its
        mean error is poor."""
        cands = [e for e in self.table if e not in self.expanded]
        if not cands:
            return None
        errs = np.stack([self.table[e] for e in self.table])
        best = errs.min(axis=0)
        second = np.sort(errs, axis=0)[1] if len(errs) > 1 else best + 1
        top, count = None, 0
        for e in cands:
            wins = int(np.sum((self.table[e] <= best) & (self.table[e] < second - 1.0)))
            if wins > count:
                top, count = e, wins
        return top

    def out_of_time(self) -> bool:
        return time.process_time() - self.t_search > self.time_budget

    # -------------------------------------------------------------- moves

    def rewrites(self, sub, with_paths=False) -> list:
        out = []
        for path, t in subterms(sub):
            if t[0] in ("num", "var", "const"):
                continue
            for _name, r in apply_at_root(t, self.index):
                out.append((replace_at(sub, path, r), path) if with_paths else
                           replace_at(sub, path, r))
        return out

    def chain(self, cand, site, sub, path):
        """Second rules applied where the first one acted and at its ancestors: two-step
        rewrites whose first step alone does not help (distribute, then expand expm1)."""
        best = None
        for k in range(len(path), -1, -1):
            p = path[:k]
            t = at(sub, p)
            for _name, r in apply_at_root(t, self.index):
                full = replace_at(cand, site, replace_at(sub, p, r))
                self.add_simplified(full)
                err = self.table.get(self.simplify(full))
                if err is not None and (best is None or err.mean() < best[0]):
                    best = (float(err.mean()), full)
        return best

    def expand_site(self, cand, path):
        sub = at(cand, path)
        first_p = self.rewrites(sub, with_paths=True)
        first = [s for s, _ in first_p]
        scored = []
        chained = []
        for s, p in first_p:
            if self.out_of_time():
                break
            c = self.chain(cand, path, s, p)
            if c is not None:
                chained.append(c)
        chained.sort(key=lambda t: t[0])
        for _, full in chained[:2]:
            self.normal_forms(self.simplify(full))
        for s in first:
            full = replace_at(cand, path, s)
            self.add_simplified(full)
            simp = self.simplify(full)
            err = self.table.get(simp, self.table.get(full))
            scored.append((float(err.mean()) if err is not None else 99.0, size(s), s))
        scored.sort(key=lambda t: (t[0], t[1]))
        for _, _, s in scored[:8]:
            if self.out_of_time():
                return
            second = []
            for s2 in self.rewrites(s):
                full = replace_at(cand, path, s2)
                self.add_simplified(full)
                err = self.table.get(self.simplify(full))
                second.append((float(err.mean()) if err is not None else 99.0, full))
            # the best second-round results also get the rational normal form: a sum
            # over a common denominator often cancels only after expansion
            second.sort(key=lambda t: t[0])
            for _, full in second[:1]:
                self.normal_forms(self.simplify(full))

    def series_at(self, cand, path, seconds=0.6):
        sub = at(cand, path)
        if self.sympy_seconds > self.time_budget * 0.5:
            return
        t = time.process_time()
        for v in free_vars(sub):
            for where in ("0", "inf", "-inf"):
                for s in series_forms(sub, v, where, seconds=seconds):
                    self.add_simplified(replace_at(cand, path, s))
        self.sympy_seconds += time.process_time() - t

    def normal_forms(self, cand):
        if self.sympy_seconds > self.time_budget * 0.35:
            return
        t = time.process_time()
        for f in rational_forms(cand):
            self.add_simplified(f)
        self.sympy_seconds += time.process_time() - t

    # -------------------------------------------------------------- driver

    def run(self) -> Result:
        notes = []
        if len(self.train) == 0:
            notes.append("no valid sample points: the expression is undefined on the range")
            return self._result(self.original, [], notes)
        if len(self.train) < 32:
            notes.append(f"only {len(self.train)} valid training points")
        self.add(self.original)
        self.add_simplified(self.original)
        self.normal_forms(self.original)
        first = [self.original, self.simplify(self.original)]
        last_best = float("inf")
        for it in range(self.iterations):
            todo = [e for e in self.ranked() if e not in self.expanded][:2]
            if it == 0:  # the input itself first: series forms must not crowd it out
                todo = list(dict.fromkeys(first + todo))[:3]
            else:
                spec = self.specialist()
                if spec is not None and spec not in todo:
                    todo.append(spec)
            if not todo or self.out_of_time():
                break
            for cand in todo:
                self.expanded.add(cand)
                if self.mean(cand) == 0.0:
                    continue
                locs = local_errors(cand, self.train)
                sites = [p for p, err in locs[: self.n_sites] if err > 0.0] or [()]
                if () not in sites:
                    sites.append(())
                for path in sites:
                    if self.out_of_time():
                        break
                    self.expand_site(cand, path)
                if cand == self.original:  # series of the whole input, once
                    self.series_at(cand, (), seconds=min(2.0, self.time_budget / 4))
                if locs and locs[0][0] != ():
                    self.series_at(cand, locs[0][0])
                self.normal_forms(cand)
            self.prune()
            best_now = self.mean(self.ranked()[0])
            # converged: already accurate and the last round found nothing better
            if best_now < 0.5 and best_now > last_best - 0.01:
                break
            last_best = best_now
        self.prune()
        branched = None
        cands = self.ranked()
        if self.use_regimes and len(cands) > 1 and self.mean(cands[0]) > 0.05:
            errs = np.stack([self.table[e] for e in cands])
            try:
                branched = regimes_mod.infer(cands, errs, self.train, self.original)
            except Exception as exc:  # a failed regime inference leaves the candidates
                notes.append(f"regime inference failed: {exc}")
            if branched is not None:
                self.add(branched)
        return self._result(None, notes, branched)

    def _tidier(self, e, spellings):
        """The cheapest of ``spellings`` that costs no more than ``e`` (10 % slack: the
        simplifier's pow(u, 3) for exp(3 * log(u)) is one libm call for two, priced 45
        against 41) and is as accurate on the training set; else ``e``."""
        best, best_cost = e, 1.1 * static_cost(e)
        for other in spellings:
            if other == e or static_cost(other) > best_cost:
                continue
            if other not in self.table:  # seen before, maybe pruned since
                self.table[other] = self.errs(other)
            if self.mean(other) <= self.mean(e) + SAME_BITS:
                best, best_cost = other, static_cost(other)
        return best

    def _test_alt(self, e) -> Alt:
        err = bits(self.test.values(e), self.test.truth) if len(self.test) else np.zeros(1)
        return Alt(e, float(err.mean()), static_cost(e), float(err.max()))

    def _result(self, forced, notes, branched=None) -> Result:
        orig = self._test_alt(self.original)
        if forced is not None or not self.table:
            best, alts = orig, [orig]
        else:
            ranked = self.ranked()
            pool = ranked[:12]
            # plus the training-set Pareto front, so cheap candidates that are nearly as
            # accurate are not crowded out by a dozen variants of one expensive series
            for e in self.front_of(ranked, tol=1e-9):
                if e not in pool:
                    pool.append(e)
            if branched is not None and branched not in pool:
                pool.append(branched)
            # report the simplified spelling where it is as accurate on the training set
            # (within SAME_BITS: (a*b)/b and a differ by a rounding, not by a formula);
            # then sympy cancels the rational parts the rules left expanded, e.g.
            # sqrt((x^3 + 1) / (x^2 - x + 1)) -> sqrt(x + 1)
            tidy = []
            memo: dict = {}
            t_tidy = time.process_time()
            for e in pool:
                simp = self.simplify(e)
                spellings = [simp]
                if time.process_time() - t_tidy < max(1.0, 0.15 * self.time_budget):
                    try:  # cancel the simplified spelling: pow(u, 6) / pow(u, 3) cancels,
                        # exp(6 * log(u)) / exp(3 * log(u)) does not
                        spellings.append(self.simplify(cancel_rational_parts(simp, memo=memo)))
                    except Exception:  # sympy failures leave the spelling as it is
                        pass
                e = respell_like(self._tidier(e, spellings), self.original)
                if e not in tidy:
                    tidy.append(e)
            pool = tidy
            alts = [self._test_alt(e) for e in pool]
            if all(a.expr != self.original for a in alts):
                alts.append(orig)
            # Choose on the training points (the test points only report): the cheapest
            # candidate as accurate as the best there (a near tie is noise; the cheaper
            # formula is the better answer).
            train = {a.expr: self.mean(a.expr) if a.expr in self.table else
                     float(self.errs(a.expr).mean()) for a in alts}
            top = min(train.values())
            tol = max(SAME_BITS, 0.02 * top)
            best = min((a for a in alts if train[a.expr] <= top + tol),
                       key=lambda a: (a.cost, train[a.expr]))
            if best.bits > orig.bits:  # never worse than the input on fresh points
                best = orig
        front = pareto(alts, tol=SAME_BITS)
        if best not in front:  # the answer is on the front it is reported with
            front = sorted(front + [best], key=lambda a: (a.cost, a.bits))
        return Result(self.original, best.expr, orig.bits, best.bits, orig.cost, best.cost,
                      front, self.ranges, self.pre, len(self.train), len(self.test),
                      self.train.dropped_invalid + self.test.dropped_invalid,
                      time.perf_counter() - self.t0, orig.max_bits, best.max_bits,
                      notes=notes, cpu_seconds=time.process_time() - self.c0)


def _commuted(e):
    """``e`` up to the order of the operands of + and * (both commute exactly in IEEE
    arithmetic too)."""
    if e[0] in ("num", "var", "const"):
        return e
    args = tuple(_commuted(a) for a in e[1:])
    if e[0] in ("+", "*"):
        args = tuple(sorted(args, key=repr))
    return (e[0],) + args


def respell_like(e, original):
    """``e`` with every sub-term that is a sub-term of ``original`` up to commutation
    spelled as the user wrote it: sympy's ordering turns ``x + 1`` into ``1 + x``, which
    is the same float function but not what the user reads as unchanged."""
    spelling = {}
    for _, t in subterms(original):
        if t[0] not in ("num", "var", "const"):
            spelling.setdefault(_commuted(t), t)

    def go(t):
        if t[0] in ("num", "var", "const"):
            return t
        hit = spelling.get(_commuted(t))
        if hit is not None:
            return hit
        return (t[0],) + tuple(go(a) for a in t[1:])

    return go(e)


def pareto(alts: list[Alt], key_cost=lambda a: a.cost, tol: float = 1e-9) -> list[Alt]:
    """The non-dominated alternatives, cheapest first, each more accurate than the last
    by more than ``tol`` bits (a costlier spelling that only wins by a rounding is
    dominated)."""
    out = []
    for a in sorted(alts, key=lambda a: (key_cost(a), a.bits)):
        if not out or a.bits < out[-1].bits - tol:
            out.append(a)
    return out


def improve(expr, pre=None, **kw) -> Result:
    """Rewrite ``expr`` to lose fewer bits over the inputs allowed by ``pre``."""
    return Search(expr, pre, **kw).run()


def measure_front(result: Result, columns: dict | None = None) -> Result:
    """Add numba-measured ns per evaluation to the front and re-take the front on it."""
    from .cost import measured_ns
    from .sampling import sample as _sample

    if columns is None:
        columns = _sample(result.original, result.pre, 256, 7).columns
    if not columns or not len(next(iter(columns.values()), [])):
        return result
    for a in result.front:
        a.ns = measured_ns(a.expr, columns)
    byexpr = {a.expr: a for a in result.front}
    result.ns_before = byexpr[result.original].ns if result.original in byexpr else \
        measured_ns(result.original, columns)
    result.ns_after = byexpr[result.best].ns if result.best in byexpr else \
        measured_ns(result.best, columns)
    result.front = pareto(result.front, key_cost=lambda a: a.ns, tol=SAME_BITS)
    return result
