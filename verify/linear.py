"""A linear model as plain data: bounded variables, rows `lhs <= a·x <= rhs`, an objective.

`verify.milp` writes its MILP here first, with no solver involved, so that the proof
checker can rebuild from a `Problem` exactly the rows a proof speaks of; `to_scip` then
hands the same rows to SCIP. The operators mirror pyscipopt's (`x + 2*y <= 3`, `quicksum`)
so the builder reads the same either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


class Var:
    """One variable: `index` (its column), `name`, bounds `lb`, `ub` (±inf when free), `integer`."""

    __slots__ = ("index", "name", "lb", "ub", "integer")
    __array_ufunc__ = None  # numpy scalars defer to our operators instead of broadcasting
    __hash__ = object.__hash__

    def __init__(self, index: int, name: str, lb: float, ub: float, integer: bool):
        self.index, self.name, self.lb, self.ub, self.integer = index, name, lb, ub, integer

    def vtype(self) -> str:
        if not self.integer:
            return "CONTINUOUS"
        return "BINARY" if self.lb >= 0 and self.ub <= 1 else "INTEGER"

    def __repr__(self):
        return f"Var({self.name})"

    def expr(self) -> Expr:
        return Expr({self: 1.0})

    def __add__(self, o): return self.expr() + o
    def __radd__(self, o): return self.expr() + o
    def __sub__(self, o): return self.expr() - o
    def __rsub__(self, o): return o + (-self.expr())
    def __mul__(self, o): return self.expr() * o
    def __rmul__(self, o): return self.expr() * o
    def __neg__(self): return -self.expr()
    def __le__(self, o): return self.expr() <= o
    def __ge__(self, o): return self.expr() >= o
    def __eq__(self, o): return self.expr() == o  # a row, as in pyscipopt


class Expr:
    """Σ coefficient·variable + constant."""

    __slots__ = ("terms", "constant")
    __array_ufunc__ = None

    def __init__(self, terms: dict | None = None, constant: float = 0.0):
        self.terms, self.constant = dict(terms or {}), float(constant)

    @staticmethod
    def of(o) -> Expr:
        if isinstance(o, Expr):
            return o
        if isinstance(o, Var):
            return o.expr()
        return Expr(constant=float(o))

    def __add__(self, o):
        o = Expr.of(o)
        terms = dict(self.terms)
        for v, a in o.terms.items():
            terms[v] = terms.get(v, 0.0) + a
        return Expr(terms, self.constant + o.constant)

    __radd__ = __add__

    def __neg__(self):
        return Expr({v: -a for v, a in self.terms.items()}, -self.constant)

    def __sub__(self, o): return self + (-Expr.of(o))
    def __rsub__(self, o): return Expr.of(o) + (-self)

    def __mul__(self, o):
        if isinstance(o, (Expr, Var)):
            raise TypeError("linear.Expr: a product of two expressions is not linear")
        o = float(o)
        return Expr({v: a * o for v, a in self.terms.items()}, self.constant * o)

    __rmul__ = __mul__

    def _row(self, o, lhs: bool, rhs: bool) -> Row:
        e = self - o  # e <= 0, e >= 0 or e == 0
        return Row({v: a for v, a in e.terms.items() if a != 0.0}, -e.constant if lhs else -math.inf,
                   -e.constant if rhs else math.inf)

    def __le__(self, o): return self._row(o, False, True)
    def __ge__(self, o): return self._row(o, True, False)
    def __eq__(self, o): return self._row(o, True, True)

    __hash__ = None


@dataclass
class Row:
    """lhs <= Σ terms[v]·v <= rhs (lhs = rhs for an equality); `name` once added."""

    terms: dict
    lhs: float
    rhs: float
    name: str = ""


def quicksum(items) -> Expr:
    out = Expr()
    for item in items:
        item = Expr.of(item)
        for v, a in item.terms.items():
            out.terms[v] = out.terms.get(v, 0.0) + a
        out.constant += item.constant
    return out


@dataclass
class Model:
    """Variables and rows in the order they were added; objective minimised."""

    name: str = "model"
    vars: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    objective: Expr = field(default_factory=Expr)

    def addVar(self, name: str, vtype: str = "C", lb: float | None = 0.0, ub: float | None = None) -> Var:
        integer = vtype in ("B", "I")
        if vtype == "B" and ub is None:
            ub = 1.0
        v = Var(len(self.vars), name, -math.inf if lb is None else float(lb), math.inf if ub is None else float(ub),
                integer)
        self.vars.append(v)
        return v

    def addCons(self, row: Row, name: str = "") -> Row:
        if not isinstance(row, Row):
            raise TypeError(f"linear.Model.addCons({name}): expected a comparison of linear expressions")
        row.name = name
        self.rows.append(row)
        return row

    def setObjective(self, expr, sense: str = "minimize"):
        if sense != "minimize":
            raise ValueError("linear.Model.setObjective: only minimisation")
        self.objective = Expr.of(expr)

    def getVars(self) -> list:
        return list(self.vars)


def scip_expr(e: Var | Expr, of: dict):
    """`e` over SCIP's variables (`of` from `to_scip`): the variable itself for a Var."""
    from pyscipopt import quicksum as scip_sum

    if isinstance(e, Var):
        return of[e]
    return scip_sum(a * of[v] for v, a in e.terms.items()) + e.constant


def to_scip(model: Model):
    """The same model in SCIP: (pyscipopt.Model, {Var: SCIP variable})."""
    from pyscipopt import Model as Scip
    from pyscipopt import quicksum as scip_sum

    scip = Scip(model.name)
    scip.hideOutput()
    of = {}
    for v in model.vars:
        vtype = {"BINARY": "B", "INTEGER": "I", "CONTINUOUS": "C"}[v.vtype()]
        of[v] = scip.addVar(v.name, vtype=vtype, lb=None if v.lb == -math.inf else v.lb,
                            ub=None if v.ub == math.inf else v.ub)
    for row in model.rows:
        e = scip_sum(a * of[v] for v, a in row.terms.items())  # row.terms: no constant
        if row.lhs == row.rhs:
            scip.addCons(e == row.rhs, name=row.name)
        elif row.lhs == -math.inf:
            scip.addCons(e <= row.rhs, name=row.name)
        else:
            scip.addCons(e >= row.lhs, name=row.name)
    scip.setObjective(scip_expr(model.objective, of), "minimize")
    return scip, of
