"""VIPR 1.0 certificates: write, read and check them in exact rational arithmetic.

VIPR is the field's format for verified MIP results (scipopt/vipr, `cert_spec_v1_0.md`;
checked there by `viprchk`). A file states a MILP (VAR, INT, OBJ, CON), the relation to
prove (RTP: infeasible, or lb <= optimum <= ub), solutions (SOL) and derived constraints
(DER), each with its reason: an assumption (`asm`), a suitable linear combination of
earlier constraints (`lin`), the same then rounded (`rnd`), the union of two branches
x <= β and x >= β+1 (`uns`), or a solution (`sol`). This module is the reader and checker;
it follows the specification to the letter and imports no solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

SENSES = ("E", "L", "G")


class ViprError(ValueError):
    """A file that is not VIPR 1.0, or a certificate that does not prove what it claims."""


@dataclass
class Constraint:
    """Σ coefs[j]·X_j  sense  rhs; `coefs` maps variable index -> nonzero Fraction."""

    name: str
    sense: str
    rhs: Fraction
    coefs: dict

    def absurd(self) -> bool:
        """0 >= β > 0, 0 <= β < 0 or 0 = β != 0: dominates every constraint."""
        if self.coefs:
            return False
        return (self.sense == "G" and self.rhs > 0) or (self.sense == "L" and self.rhs < 0) or (
            self.sense == "E" and self.rhs != 0)

    def dominates(self, other: Constraint) -> bool:
        if self.absurd():
            return True
        if self.coefs != other.coefs:
            return False
        if other.sense == "G":
            return self.sense in "GE" and self.rhs >= other.rhs
        if other.sense == "L":
            return self.sense in "LE" and self.rhs <= other.rhs
        return self.sense == "E" and self.rhs == other.rhs


@dataclass
class Derived:
    """A DER line: the constraint, its reason (kind, data) and the last index that uses it."""

    constraint: Constraint
    kind: str
    data: tuple
    last_use: int = -1


@dataclass
class Vipr:
    """One certificate. rtp: ("infeas",) or ("range", lb, ub) with None for -inf / inf."""

    variables: list
    integers: list
    minimize: bool
    objective: dict
    constraints: list
    n_bounds: int
    rtp: tuple
    solutions: list = field(default_factory=list)  # [(name, {index: Fraction})]
    derived: list = field(default_factory=list)


# ---------------------------------------------------------------- numbers and writing


def number(text: str) -> Fraction:
    try:
        return Fraction(text)
    except (ValueError, ZeroDivisionError):
        raise ViprError(f"not a rational value: {text!r}") from None


def fmt(x: Fraction) -> str:
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _terms(coefs: dict, objective: dict | None = None) -> str:
    if objective is not None and coefs == objective:
        return "OBJ"
    return " ".join([str(len(coefs))] + [f"{j} {fmt(a)}" for j, a in coefs.items()])


def constraint_text(c: Constraint, objective: dict | None = None) -> str:
    return f"{c.name} {c.sense} {fmt(c.rhs)} {_terms(c.coefs, objective)}"


def reason_text(d: Derived) -> str:
    if d.kind in ("asm", "sol"):
        return f"{{ {d.kind} }}"
    if d.kind == "uns":
        return "{ uns " + " ".join(str(i) for i in d.data) + " }"
    return "{ " + d.kind + " " + " ".join([str(len(d.data))] + [f"{i} {fmt(a)}" for i, a in d.data]) + " }"


def write(v: Vipr, out, comment: str = "") -> None:
    """Write `v` to the text stream `out` in VIPR 1.0."""
    for line in comment.splitlines():
        out.write(f"% {line}\n")
    out.write("VER 1.0\n")
    out.write(f"VAR {len(v.variables)}\n" + "\n".join(v.variables) + "\n")
    out.write(f"INT {len(v.integers)}\n" + " ".join(str(i) for i in v.integers) + "\n")
    out.write(f"OBJ {'min' if v.minimize else 'max'}\n{_terms(v.objective)}\n")
    out.write(f"CON {len(v.constraints)} {v.n_bounds}\n")
    for c in v.constraints:
        out.write(constraint_text(c) + "\n")
    if v.rtp[0] == "infeas":
        out.write("RTP infeas\n")
    else:
        lb, ub = v.rtp[1:]
        out.write(f"RTP range {'-inf' if lb is None else fmt(lb)} {'inf' if ub is None else fmt(ub)}\n")
    out.write(f"SOL {len(v.solutions)}\n")
    for name, values in v.solutions:
        out.write(f"{name} {_terms(values)}\n")
    out.write(f"DER {len(v.derived)}\n")
    for d in v.derived:
        out.write(f"{constraint_text(d.constraint, v.objective)} {reason_text(d)} {d.last_use}\n")


# ---------------------------------------------------------------- reading


class _Tokens:
    def __init__(self, text: str):
        lines = text.splitlines()
        while lines and (lines[0].startswith("%") or not lines[0].strip()):
            lines.pop(0)
        self.items = " ".join(lines).split()
        self.i = 0

    def next(self, what: str) -> str:
        if self.i >= len(self.items):
            raise ViprError(f"the file ends where {what} should be")
        self.i += 1
        return self.items[self.i - 1]

    def keyword(self, word: str):
        got = self.next(word)
        if got != word:
            raise ViprError(f"expected {word!r}, found {got!r} (token {self.i})")

    def count(self, what: str) -> int:
        text = self.next(what)
        if not text.isdigit():
            raise ViprError(f"{what}: expected a nonnegative integer, found {text!r}")
        return int(text)

    def index(self, what: str, limit: int) -> int:
        text = self.next(what)
        if not (text.isdigit() or (text.startswith("-") and text[1:].isdigit())):
            raise ViprError(f"{what}: expected an index, found {text!r}")
        i = int(text)
        if not 0 <= i < limit:
            raise ViprError(f"{what}: index {i} out of range [0, {limit})")
        return i


def _read_terms(tok: _Tokens, n_vars: int, objective: dict | None, what: str) -> dict:
    first = tok.next(what)
    if first == "OBJ" and objective is not None:
        return dict(objective)
    if not first.isdigit():
        raise ViprError(f"{what}: expected a term count or OBJ, found {first!r}")
    coefs = {}
    for _ in range(int(first)):
        j = tok.index(f"{what}: variable", n_vars)
        if j in coefs:
            raise ViprError(f"{what}: variable {j} appears twice")
        a = number(tok.next(f"{what}: coefficient"))
        if a != 0:
            coefs[j] = a
    return coefs


def _read_constraint(tok: _Tokens, n_vars: int, objective: dict | None, what: str) -> Constraint:
    name = tok.next(what)
    sense = tok.next(f"{what} {name}: sense")
    if sense not in SENSES:
        raise ViprError(f"{what} {name}: sense must be E, L or G, found {sense!r}")
    rhs = number(tok.next(f"{what} {name}: right-hand side"))
    return Constraint(name, sense, rhs, _read_terms(tok, n_vars, objective, f"{what} {name}"))


def read(text: str) -> Vipr:
    """Parse a VIPR 1.0 file's text; raises ViprError naming the first problem."""
    tok = _Tokens(text)
    tok.keyword("VER")
    if tok.next("the version") != "1.0":
        raise ViprError("only VIPR version 1.0 is read")
    tok.keyword("VAR")
    n = tok.count("VAR count")
    variables = [tok.next("a variable name") for _ in range(n)]
    tok.keyword("INT")
    integers = [tok.index("INT", n) for _ in range(tok.count("INT count"))]
    tok.keyword("OBJ")
    sense = tok.next("the objective sense")
    if sense not in ("min", "max"):
        raise ViprError(f"OBJ: sense must be min or max, found {sense!r}")
    objective = _read_terms(tok, n, None, "OBJ")
    tok.keyword("CON")
    m, b = tok.count("CON count"), tok.count("CON bound count")
    if b > m:
        raise ViprError(f"CON: {b} bound constraints of only {m}")
    constraints = [_read_constraint(tok, n, objective, "CON") for _ in range(m)]
    tok.keyword("RTP")
    kind = tok.next("RTP kind")
    if kind == "infeas":
        rtp = ("infeas",)
    elif kind == "range":
        lb, ub = tok.next("RTP lower bound"), tok.next("RTP upper bound")
        rtp = ("range", None if lb == "-inf" else number(lb), None if ub == "inf" else number(ub))
    else:
        raise ViprError(f"RTP: expected infeas or range, found {kind!r}")
    tok.keyword("SOL")
    solutions = []
    for _ in range(tok.count("SOL count")):
        name = tok.next("a solution name")
        solutions.append((name, _read_terms(tok, n, None, f"SOL {name}")))
    tok.keyword("DER")
    d = tok.count("DER count")
    derived = []
    for k in range(d):
        idx = m + k
        c = _read_constraint(tok, n, objective, "DER")
        tok.keyword("{")
        reason = tok.next(f"DER {c.name}: reason")
        if reason in ("asm", "sol"):
            data = ()
        elif reason in ("lin", "rnd"):
            data = tuple((tok.index(f"DER {c.name}: {reason} index", idx), number(tok.next(f"DER {c.name}: multiplier")))
                         for _ in range(tok.count(f"DER {c.name}: {reason} count")))
        elif reason == "uns":
            data = tuple(tok.index(f"DER {c.name}: uns index", idx) for _ in range(4))
        else:
            raise ViprError(f"DER {c.name}: unknown reason {reason!r}")
        tok.keyword("}")
        last = tok.next(f"DER {c.name}: last-use index")
        try:
            last_use = int(last)
        except ValueError:
            raise ViprError(f"DER {c.name}: last-use index must be an integer, found {last!r}") from None
        derived.append(Derived(c, reason, data, last_use))
    if tok.i != len(tok.items):
        raise ViprError(f"unexpected text after the DER section: {tok.items[tok.i]!r}")
    return Vipr(variables, integers, sense == "min", objective, constraints, b, rtp, solutions, derived)


# ---------------------------------------------------------------- checking


def _combine(constraints, data, what: str) -> Constraint:
    """The suitable linear combination Σ λ_i C_i (spec: 'Suitable linear combinations')."""
    seen, coefs, rhs, sign = set(), {}, Fraction(0), 0
    for i, lam in data:
        if i in seen:
            raise ViprError(f"{what}: constraint {i} appears twice")
        seen.add(i)
        c = constraints[i]
        s = lam * {"G": 1, "E": 0, "L": -1}[c.sense]
        if s != 0:
            if sign and (s > 0) != (sign > 0):
                raise ViprError(f"{what}: not a suitable combination (constraint {i} has the wrong sign)")
            sign = 1 if s > 0 else -1
        for j, a in c.coefs.items():
            coefs[j] = coefs.get(j, 0) + lam * a
        rhs += lam * c.rhs
    return Constraint("", {1: "G", 0: "E", -1: "L"}[sign], rhs, {j: a for j, a in coefs.items() if a != 0})


def _branch_pair(a: Constraint, b: Constraint, integer: set) -> bool:
    """a: αx <= β and b: αx >= β+1 (either order), β integer, α integral on integer variables."""
    if a.sense == "G":
        a, b = b, a
    if a.sense != "L" or b.sense != "G" or a.coefs != b.coefs or not a.coefs:
        return False
    return (a.rhs.denominator == 1 and b.rhs == a.rhs + 1
            and all(j in integer and x.denominator == 1 for j, x in a.coefs.items()))


def check(v: Vipr) -> None:
    """Verify the certificate; raises ViprError with the first reason it does not hold."""
    m = len(v.constraints)
    integer = set(v.integers)
    obj_c = Constraint("OBJ", "G", Fraction(0), v.objective)
    for name, values in v.solutions:
        _check_solution(v, name, values, integer)
    constraints = list(v.constraints)
    assumptions = [frozenset()] * m
    last_use = [-1] * m
    for k, d in enumerate(v.derived):
        idx, c, what = m + k, d.constraint, f"DER {d.constraint.name} (index {m + k})"
        refs = [i for i, _ in d.data] if d.kind in ("lin", "rnd") else list(d.data)
        for i in refs:
            if i >= idx:
                raise ViprError(f"{what}: refers to constraint {i}, not earlier")
            if last_use[i] != -1 and idx > last_use[i]:
                raise ViprError(f"{what}: refers to constraint {i} after its last use {last_use[i]}")
        if d.kind == "asm":
            a = frozenset([idx])
        elif d.kind in ("lin", "rnd"):
            comb = _combine(constraints, d.data, what)
            if d.kind == "rnd":
                if comb.sense == "E" or any(j not in integer or x.denominator != 1 for j, x in comb.coefs.items()):
                    raise ViprError(f"{what}: rnd of a combination that cannot be rounded")
                comb.rhs = Fraction(math.floor(comb.rhs) if comb.sense == "L" else math.ceil(comb.rhs))
            if not comb.dominates(c):
                raise ViprError(f"{what}: the {d.kind} combination does not dominate the constraint")
            a = frozenset().union(*(assumptions[i] for i, _ in d.data))
        elif d.kind == "uns":
            i1, l1, i2, l2 = d.data
            if not (constraints[i1].dominates(c) and constraints[i2].dominates(c)):
                raise ViprError(f"{what}: a branch's conclusion does not dominate the constraint")
            if not _branch_pair(constraints[l1], constraints[l2], integer):
                raise ViprError(f"{what}: constraints {l1} and {l2} are not a branching x <= β, x >= β+1")
            a = (assumptions[i1] - {l1}) | (assumptions[i2] - {l2})
        else:  # sol
            values = [_objective_value(v, s) for _, s in v.solutions]
            if not values:
                raise ViprError(f"{what}: a sol reason needs a solution")
            best = min(values) if v.minimize else max(values)
            bound = Constraint("", "L" if v.minimize else "G", best, v.objective)
            if not bound.dominates(c):
                raise ViprError(f"{what}: the best solution does not imply the constraint")
            a = frozenset()
        if d.last_use != -1 and d.last_use < idx:
            raise ViprError(f"{what}: last-use index {d.last_use} before the constraint itself")
        constraints.append(c)
        assumptions.append(a)
        last_use.append(d.last_use)
    if not v.derived:
        final, final_a = None, None
    else:
        final, final_a = constraints[-1], assumptions[-1]
    if v.rtp[0] == "infeas":
        if final is None or final_a or not final.absurd():
            raise ViprError("RTP infeas: the last derived constraint is not an absurdity free of assumptions")
        return
    lb, ub = v.rtp[1:]
    goal = (lb, "G") if v.minimize else (ub, "L")
    if goal[0] is not None:
        want = Constraint("OBJ", goal[1], goal[0], obj_c.coefs)
        if final is None or final_a or not final.dominates(want):
            raise ViprError(f"RTP range: the last derived constraint does not prove OBJ {'>=' if v.minimize else '<='}"
                            f" {fmt(goal[0])} free of assumptions")
    other = ub if v.minimize else lb
    if other is not None:
        values = [_objective_value(v, s) for _, s in v.solutions]
        if not any((x <= other) if v.minimize else (x >= other) for x in values):
            raise ViprError(f"RTP range: no solution reaches the bound {fmt(other)}")


def _objective_value(v: Vipr, values: dict) -> Fraction:
    return sum((a * values.get(j, 0) for j, a in v.objective.items()), Fraction(0))


def _check_solution(v: Vipr, name: str, values: dict, integer: set) -> None:
    for j, x in values.items():
        if j in integer and x.denominator != 1:
            raise ViprError(f"SOL {name}: integer variable {v.variables[j]} has value {fmt(x)}")
    for c in v.constraints:
        act = sum((a * values.get(j, 0) for j, a in c.coefs.items()), Fraction(0))
        if not {"E": act == c.rhs, "L": act <= c.rhs, "G": act >= c.rhs}[c.sense]:
            raise ViprError(f"SOL {name}: violates constraint {c.name}")


# ---------------------------------------------------------------- a linear model in VIPR


@dataclass
class ModelIndex:
    """Where a `verify.linear.Model` landed in a VIPR CON section.

    lower[j], upper[j]: the bound constraints of variable j; sides[i]: (G, L, E) indices of
    row i (None where the row has no such side); one: the variable fixed to 1 that carries
    the objective's constant (VIPR objectives have none)."""

    lower: list
    upper: list
    sides: list
    one: int


def from_linear(model) -> tuple[Vipr, ModelIndex]:
    """The MILP of a `verify.linear.Model` as a VIPR certificate without RTP, SOL or DER.

    Every number is the exact rational value of its float; every variable needs finite
    bounds (the bound constraints are what turn LP duals into bounds)."""
    names = [v.name for v in model.vars] + ["objective_constant"]
    one = len(model.vars)
    lows, highs = [v.lb for v in model.vars] + [1.0], [v.ub for v in model.vars] + [1.0]
    for name, lo, hi in zip(names, lows, highs):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ViprError(f"variable {name}: a proof needs finite bounds, got [{lo}, {hi}]")
    objective = {v.index: Fraction(a) for v, a in model.objective.terms.items() if a != 0}
    if model.objective.constant != 0:
        objective[one] = Fraction(model.objective.constant)
    objective = dict(sorted(objective.items()))
    cons, lower, upper = [], [], []
    for j, (name, lo, hi) in enumerate(zip(names, lows, highs)):
        lower.append(len(cons))
        cons.append(Constraint(f"lb:{name}", "G", Fraction(lo), {j: Fraction(1)}))
        upper.append(len(cons))
        cons.append(Constraint(f"ub:{name}", "L", Fraction(hi), {j: Fraction(1)}))
    n_bounds, sides, seen = len(cons), [], set()
    for i, row in enumerate(model.rows):
        name = row.name or f"row{i}"
        if name in seen:
            name = f"{name}#{i}"
        seen.add(name)
        coefs = {v.index: Fraction(a) for v, a in sorted(row.terms.items(), key=lambda t: t[0].index)}
        if row.lhs == row.rhs:
            sides.append((None, None, len(cons)))
            cons.append(Constraint(name, "E", Fraction(row.rhs), coefs))
            continue
        g = l_ = None
        if math.isfinite(row.lhs):
            g = len(cons)
            cons.append(Constraint(name if not math.isfinite(row.rhs) else f"{name}.lhs", "G", Fraction(row.lhs), coefs))
        if math.isfinite(row.rhs):
            l_ = len(cons)
            cons.append(Constraint(name if not math.isfinite(row.lhs) else f"{name}.rhs", "L", Fraction(row.rhs), coefs))
        sides.append((g, l_, None))
    integers = [v.index for v in model.vars if v.integer]
    vipr = Vipr(names, integers, True, objective, cons, n_bounds, ("range", None, None))
    return vipr, ModelIndex(lower, upper, sides, one)
