"""Proofs that no plan is cheaper than a bound, as VIPR 1.0 files anyone can re-check.

`prove(problem, plan, directory)` runs a branch-and-bound of our own over SCIP's LP
interface (`pyscipopt.LP`, warm-started from node to node) on the MILP that `verify.milp`
writes (`model`, TIGHT), and writes its tree as a VIPR certificate: per leaf, a bound
justified by the LP's dual multipliers y, or an infeasibility justified by a Farkas ray;
per branching, the union of the two children (`uns`). A leaf's bound from ANY y is valid
because every variable is bounded (Neumaier-Shcherbina):

    L(y) = Σ_i y_i·(lhs_i if y_i > 0 else rhs_i) + Σ_j min(r_j l_j, r_j u_j),  r = c - Aᵀy,

evaluated in rationals from the float y, so float LP solves guide the search and the
proof still holds exactly. Branching follows the geometry: first the arrival binaries,
then the avoidance disjunction the LP point penetrates deepest, then the most fractional.

Vehicles decompose: dropping the constraints that couple them is a relaxation
(`verify.restrict`), so the sum of per-vehicle proven bounds bounds the coupled problem.
A manifest (`proof.json`) lists the parts and how they combine; `verify.check_proof`
re-checks everything without a solver.
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from pyscipopt import LP

from .exact import check, relative_gap
from .milp import model
from .problem import Plan, Problem, plan_to_dict, restrict, restrict_plan, write_atomic, write_json_atomic
from .proofcheck import MANIFEST
from .vipr import Constraint, Derived, fmt, from_linear, write

SCHEMA_VERSION = 1
_DUAL_BITS = 40  # duals are rounded to multiples of 2^-40: any y gives a valid bound, short ones a short file
_INTEGRAL = 1e-6


@dataclass(frozen=True)
class ProofLimits:
    """gap: relative gap (cost - bound) / cost at which a node counts as closed; time_limit s
    and node_limit for the whole proof (when reached, every open node becomes a leaf with
    its own bound: the proof stays valid, only weaker); decompose: one proof per vehicle
    when no formation ties them together."""

    gap: float = 1e-3
    time_limit: float = 60.0
    node_limit: int | None = None
    decompose: bool = True

    def __post_init__(self):
        if not 0 <= self.gap < 1:
            raise ValueError(f"ProofLimits.gap: must be in [0, 1), got {self.gap!r}")
        if not (self.time_limit > 0 and math.isfinite(self.time_limit)):
            raise ValueError(f"ProofLimits.time_limit: must be a finite number > 0, got {self.time_limit!r}")
        if self.node_limit is not None and self.node_limit < 1:
            raise ValueError(f"ProofLimits.node_limit: must be >= 1, got {self.node_limit!r}")


@dataclass
class Proof:
    """What `prove` wrote: bounds as exact fractions, the parts, nodes and seconds."""

    directory: Path
    lower_bound: Fraction
    upper_bound: Fraction
    parts: list = field(default_factory=list)
    nodes: int = 0
    seconds: float = 0.0

    @property
    def gap(self) -> float:
        return relative_gap(self.upper_bound, self.lower_bound)


@dataclass
class _Node:
    kind: str  # "bound", "infeasible" or "branch"
    bound: Fraction | None = None  # None: no plan in this node
    rows: list = field(default_factory=list)  # [(CON index, multiplier · 2^B)]
    reduced: dict = field(default_factory=dict)  # variable -> r_j · 2^(S+B)
    var: int = -1
    children: tuple = ()


class _Tree:
    """The branch-and-bound of one part: `node({})` explores the tree and returns its root."""

    def __init__(self, milp, upper: Fraction, limits: ProofLimits, deadline: float):
        self.milp, self.limits, self.deadline = milp, limits, deadline
        self.vipr, self.index = from_linear(milp.linear)
        v = self.vipr
        self.lo = [c.rhs for c in v.constraints[0 : v.n_bounds : 2]]
        self.hi = [c.rhs for c in v.constraints[1 : v.n_bounds : 2]]
        self.c = dict(v.objective)
        self.upper = upper
        self.binaries = list(v.integers)
        n = len(v.variables)
        self.lp = LP("proof", "minimize")
        inf = self.lp.infinity()
        self.lp.addCols([[] for _ in range(n)], [float(self.c.get(j, 0)) for j in range(n)],
                        [float(x) for x in self.lo], [float(x) for x in self.hi])
        rows = milp.linear.rows
        self.lp.addRows([[(var.index, a) for var, a in r.terms.items()] for r in rows],
                        [r.lhs if math.isfinite(r.lhs) else -inf for r in rows],
                        [r.rhs if math.isfinite(r.rhs) else inf for r in rows])
        # every number is a float's exact value, a dyadic rational: times 2^S they are
        # integers, and the bounds below are sums of integer products (no gcd per step)
        numbers = [*self.lo, *self.hi, *self.c.values()]
        for con in v.constraints:
            numbers.append(con.rhs)
            numbers.extend(con.coefs.values())
        self.bits = max(x.denominator.bit_length() - 1 for x in numbers)
        if any(x.denominator & (x.denominator - 1) for x in numbers):
            raise ValueError("proof: the model has a number that is not a float's value")

        def scaled(x: Fraction) -> int:
            return x.numerator << (self.bits - (x.denominator.bit_length() - 1))

        self.lo_int, self.hi_int = [scaled(x) for x in self.lo], [scaled(x) for x in self.hi]
        self.c_int = {j: scaled(a) for j, a in self.c.items()}
        self.side_int = [scaled(con.rhs) for con in v.constraints]
        self.coefs_int = []
        for g, l_, e in self.index.sides:
            con = v.constraints[next(i for i in (g, l_, e) if i is not None)]
            self.coefs_int.append([(j, scaled(a)) for j, a in con.coefs.items()])
        self.fixed: dict = {}
        self.nodes = 0
        self.arrival = [r.index for row in milp.reached for r in row if hasattr(r, "index")]
        self.disjunctions = list(milp.faces.items())

    # ------------------------------------------------------------ LP and bounds

    def _fix(self, fixed: dict):
        for j in set(self.fixed) - set(fixed):
            self.lp.chgBound(j, float(self.lo[j]), float(self.hi[j]))
        for j, x in fixed.items():
            if self.fixed.get(j) != x:
                self.lp.chgBound(j, float(x), float(x))
        self.fixed = dict(fixed)

    def bound(self, y, objective: bool, fixed: dict):
        """L(y) in rationals, with the CON multipliers and reduced costs that prove it
        (as integers: multipliers over 2^B, reduced costs over 2^(S+B); `_Node`)."""
        B, S = _DUAL_BITS, self.bits
        rows, r, total = [], dict(self.c_int) if objective else {}, 0
        if objective:
            r = {j: a << B for j, a in r.items()}
        for i, yi in enumerate(y):
            q = round(yi * 2**B)
            if q == 0:
                continue
            g, l_, e = self.index.sides[i]
            k = e if e is not None else (g if q > 0 else l_)
            if k is None:
                continue  # a multiplier of the wrong sign for a one-sided row: drop it (any y is valid)
            rows.append((k, q))
            total += q * self.side_int[k]
            for j, a in self.coefs_int[i]:
                r[j] = r.get(j, 0) - q * a
        total <<= S
        reduced = {j: x for j, x in r.items() if x != 0}
        for j, x in reduced.items():
            if j in fixed:
                total += x * (fixed[j] << S)
            else:
                total += x * (self.lo_int[j] if x > 0 else self.hi_int[j])
        return Fraction(total, 1 << (2 * S + B)), rows, reduced

    def solve(self, fixed: dict):
        self._fix(fixed)
        self.lp.solve()
        if self.lp.isOptimal():
            return "optimal", self.lp.getPrimal(), self.lp.getDual()
        if not self.lp.isPrimalFeasible():
            ray = self.lp.getDualRay()
            if ray is not None:
                return "infeasible", None, ray
        return "unresolved", None, None

    # ------------------------------------------------------------ branching

    def branch_var(self, x, fixed: dict) -> tuple[int, int] | None:
        """(variable, value of the child to explore first), or None when x is integral."""

        def frac(j):
            return min(x[j], 1 - x[j]) if j not in fixed else 0.0

        arrival = [j for j in self.arrival if frac(j) > _INTEGRAL]
        if arrival:
            j = max(arrival, key=frac)
            return j, round(x[j])
        best, depth = None, _INTEGRAL
        for (c, _, t), faces in self.disjunctions:
            pos = self.milp.position[c][t]
            p = [x[q.index] if hasattr(q, "index") else float(q) for q in pos]
            slack = [(b - p[f // 2]) if f % 2 == 0 else (p[f // 2] - b) for f, _, b in faces]
            open_ = [(s, var.index) for s, (_, var, _) in zip(slack, faces) if hasattr(var, "index")
                     and frac(var.index) > _INTEGRAL]
            if open_ and -max(slack) > depth:
                depth, best = -max(slack), max(open_)[1]
        if best is not None:
            return best, 1  # the face with most room holds first
        rest = [j for j in self.binaries if frac(j) > _INTEGRAL]
        if rest:
            j = max(rest, key=frac)
            return j, round(x[j])
        return None

    def cutoff(self) -> Fraction:
        return self.upper - Fraction(self.limits.gap) * abs(self.upper)

    def out_of_budget(self) -> bool:
        return time.perf_counter() > self.deadline or (
            self.limits.node_limit is not None and self.nodes >= self.limits.node_limit)

    def node(self, fixed: dict) -> _Node:
        self.nodes += 1
        status, x, y = self.solve(fixed)
        pick = None
        if status == "optimal":
            total, rows, reduced = self.bound(y, True, fixed)
            leaf = _Node("bound", total, rows, reduced)
            if total >= self.cutoff() or self.out_of_budget():
                return leaf
            pick = self.branch_var(x, fixed)
            if pick is None:
                self.upper = min(self.upper, total)  # an integral LP point: a plan of about that cost
                return leaf
        elif status == "infeasible":
            for ray in (y, [-a for a in y]):
                total, rows, reduced = self.bound(ray, False, fixed)
                if total > 0:
                    return _Node("infeasible", None, rows, reduced)
        if pick is None:  # no LP answer that proves anything here: split on any free binary
            pick = next(((j, 0) for j in self.binaries if j not in fixed), None)
            if pick is None:
                raise RuntimeError("proof: an LP with every binary fixed is neither solved nor proven infeasible")
        j, first = pick
        kids = {v: self.node({**fixed, j: v}) for v in (first, 1 - first)}
        return _Node("branch", None, var=j, children=(kids[0], kids[1]))

    # ------------------------------------------------------------ VIPR

    def derivations(self, root: _Node) -> tuple[list, Fraction | None]:
        """The DER lines of the tree and the root's bound (None: the part is infeasible)."""
        out, m, obj = [], len(self.vipr.constraints), self.c

        def add(c: Constraint, kind: str, data=()) -> int:
            out.append(Derived(c, kind, tuple(data)))
            return m + len(out) - 1

        def conclusion(name, bound):
            return Constraint(name, "G", Fraction(1), {}) if bound is None else Constraint(name, "G", bound, obj)

        stack = [(root, {}, None, 0)]  # explicit stack: trees can be deeper than Python's recursion
        results: dict = {}
        while stack:
            node, path, asms, state = stack.pop()
            key = id(node)
            if node.kind != "branch":
                data = [(k, Fraction(q, 1 << _DUAL_BITS)) for k, q in node.rows]
                for j, x in node.reduced.items():
                    rj = Fraction(x, 1 << (self.bits + _DUAL_BITS))
                    if j in path and (path[j][1] == 1) == (rj > 0):
                        data.append((path[j][0], rj))  # the branching bound itself
                    else:
                        data.append((self.index.lower[j] if rj > 0 else self.index.upper[j], rj))
                results[key] = (add(conclusion(f"leaf{len(out)}", node.bound), "lin", data), node.bound)
                continue
            j = node.var
            if state == 0:
                a0 = add(Constraint(f"x{j}<=0.{len(out)}", "L", Fraction(0), {j: Fraction(1)}), "asm")
                stack.append((node, path, a0, 1))
                stack.append((node.children[0], {**path, j: (a0, 0)}, None, 0))
            elif state == 1:
                a0 = asms
                a1 = add(Constraint(f"x{j}>=1.{len(out)}", "G", Fraction(1), {j: Fraction(1)}), "asm")
                stack.append((node, path, (a0, a1), 2))
                stack.append((node.children[1], {**path, j: (a1, 1)}, None, 0))
            else:
                a0, a1 = asms
                (i0, b0), (i1, b1) = results.pop(id(node.children[0])), results.pop(id(node.children[1]))
                bound = b1 if b0 is None else b0 if b1 is None else min(b0, b1)
                results[key] = (add(conclusion(f"node{len(out)}", bound), "uns", (i0, a0, i1, a1)), bound)
        return out, results[id(root)][1]


def prove(problem: Problem, plan: Plan, directory, limits: ProofLimits | None = None) -> Proof:
    """Write a proof that no plan of `problem` costs less than the returned lower bound into
    `directory` (`proof.json`, one VIPR file per part, the plan); `plan` must pass the exact
    check: its exact cost is the upper bound."""
    limits = ProofLimits() if limits is None else limits
    t0 = time.perf_counter()
    feas = check(problem, plan)
    if not feas.feasible:
        raise ValueError(f"plan: not exactly feasible ({feas.violations[0].describe()}); a proof needs a feasible plan")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    C = len(problem.vehicles)
    split = limits.decompose and C > 1 and problem.formation is None  # a formation would be dropped: too weak
    groups = [[c] for c in range(C)] if split else [list(range(C))]
    parts, nodes, lower = [], 0, Fraction(0)
    for k, vehicles in enumerate(groups):
        sub = restrict(problem, vehicles)
        upper = feas.cost if len(groups) == 1 else check(sub, restrict_plan(plan, vehicles)).cost
        left = limits.time_limit - (time.perf_counter() - t0)
        tree = _Tree(model(sub), upper, limits, time.perf_counter() + left / (len(groups) - k))
        ts = time.perf_counter()
        root = tree.node({})
        derived, bound = tree.derivations(root)
        vipr = tree.vipr
        vipr.derived = derived
        vipr.rtp = ("infeas",) if bound is None else ("range", bound, None)
        name = f"part-{k}.vipr"
        text = io.StringIO()
        write(vipr, text, comment=f"uavjax proof: vehicles {vehicles} of the problem, {tree.nodes} nodes")
        body = text.getvalue().encode()
        write_atomic(directory / name, lambda f, body=body: f.write(body))
        parts.append({"file": name, "vehicles": vehicles, "lower_bound": fmt(bound) if bound is not None else "inf",
                      "lower_bound_float": float(bound) if bound is not None else math.inf, "nodes": tree.nodes,
                      "seconds": round(time.perf_counter() - ts, 3)})
        nodes += tree.nodes
        if bound is None:
            raise RuntimeError(f"proof: vehicles {vehicles} have no plan, yet the given plan passed the exact check")
        lower += bound
    write_json_atomic(directory / "plan.json", plan_to_dict(plan))
    proof = Proof(directory, lower, feas.cost, parts, nodes, time.perf_counter() - t0)
    write_json_atomic(directory / MANIFEST, {
        "schema_version": SCHEMA_VERSION, "kind": "uavjax.proof", "format": "VIPR 1.0", "formulation": "TIGHT",
        "combination": "sum: each part is the problem restricted to its vehicles (verify.restrict), a relaxation",
        "parts": parts, "lower_bound": fmt(lower), "lower_bound_float": float(lower), "plan": "plan.json",
        "upper_bound": fmt(feas.cost), "upper_bound_float": float(feas.cost), "gap": proof.gap, "nodes": nodes,
        "seconds": round(proof.seconds, 3)})
    return proof
