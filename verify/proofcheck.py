"""Re-check a proof directory (`verify.prove`) in exact rational arithmetic, with no solver.

`check_proof(directory, problem)`:
1. the manifest's parts cover every vehicle of the problem exactly once;
2. each part's VIPR file is a valid VIPR 1.0 certificate (`verify.vipr.check`), and its
   MILP (VAR, INT, OBJ, CON) is exactly the one `verify.milp.model` writes for the problem
   restricted to the part's vehicles (`verify.restrict`): so it proves a bound on that
   problem, not on some other one;
3. the parts form a relaxation: each is the problem on a subset of the vehicles with the
   constraints between different subsets dropped, and the cost is a sum over vehicles, so
   the sum of the parts' bounds is a lower bound of the whole; the manifest claims no more;
4. the plan passes the exact check (`verify.check`) and its exact cost is the upper bound.

Nothing here imports a solver (a test runs it with pyscipopt made unimportable).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from .exact import check, relative_gap
from .milp import model
from .problem import ContractError, Problem, plan_from_dict, restrict
from .vipr import ViprError, fmt, from_linear, read
from .vipr import check as check_vipr

MANIFEST = "proof.json"


@dataclass(frozen=True)
class ProofCheck:
    """valid, or the first reason it is not; the proven bounds (exact) and the gap."""

    valid: bool
    reason: str | None
    lower_bound: Fraction | None = None
    upper_bound: Fraction | None = None
    parts: int = 0
    seconds: float = 0.0

    @property
    def gap(self) -> float | None:
        return relative_gap(self.upper_bound, self.lower_bound)

    def describe(self) -> str:
        if not self.valid:
            return f"INVALID: {self.reason}"
        return (f"VALID: no plan costs less than {float(self.lower_bound):.9g} (exact {fmt(self.lower_bound)}); "
                f"the plan costs {float(self.upper_bound):.9g}; proven gap {self.gap:.3g}; {self.parts} part(s)")


class _Invalid(Exception):
    pass


def _fraction(value, what: str) -> Fraction:
    try:
        return Fraction(str(value))
    except (ValueError, ZeroDivisionError):
        raise _Invalid(f"{what}: not a rational number: {value!r}") from None


def _same_model(got, want, what: str) -> None:
    """The file's MILP must be exactly the problem's: names, integrality, objective, rows."""
    if got.variables != want.variables:
        first = next((i for i, (a, b) in enumerate(zip(got.variables, want.variables)) if a != b),
                     min(len(got.variables), len(want.variables)))
        raise _Invalid(f"{what}: VAR differs from the problem's model at variable {first} "
                       f"({len(got.variables)} variables, the problem has {len(want.variables)})")
    if got.integers != want.integers:
        raise _Invalid(f"{what}: INT differs from the problem's model")
    if not got.minimize or got.objective != want.objective:
        raise _Invalid(f"{what}: OBJ differs from the problem's model")
    if got.n_bounds != want.n_bounds or len(got.constraints) != len(want.constraints):
        raise _Invalid(f"{what}: CON has {len(got.constraints)} constraints ({got.n_bounds} bounds), "
                       f"the problem's model {len(want.constraints)} ({want.n_bounds})")
    for a, b in zip(got.constraints, want.constraints):
        if a != b:
            raise _Invalid(f"{what}: constraint {a.name} differs from the problem's {b.name}")


def _check(directory: Path, problem: Problem) -> tuple[Fraction, Fraction, int]:
    try:
        manifest = json.loads((directory / MANIFEST).read_text())
    except FileNotFoundError:
        raise _Invalid(f"{directory / MANIFEST}: no manifest") from None
    except json.JSONDecodeError as e:
        raise _Invalid(f"{MANIFEST}: not JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("schema_version") != 1 or manifest.get("format") != "VIPR 1.0":
        raise _Invalid(f"{MANIFEST}: expected schema_version 1 and format 'VIPR 1.0'")
    if manifest.get("formulation") != "TIGHT":
        raise _Invalid(f"{MANIFEST}.formulation: only TIGHT proofs are checked, got {manifest.get('formulation')!r}")
    parts = manifest.get("parts")
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise _Invalid(f"{MANIFEST}.parts: a nonempty list of objects")
    if not all(isinstance(p.get("vehicles"), list) and all(isinstance(c, int) for c in p["vehicles"]) for p in parts):
        raise _Invalid(f"{MANIFEST}.parts[].vehicles: lists of vehicle indices")
    covered = [c for part in parts for c in (part.get("vehicles") or [])]
    C = len(problem.vehicles)
    if sorted(covered) != list(range(C)):
        raise _Invalid(f"{MANIFEST}.parts: the parts' vehicles {covered} must cover vehicles 0..{C - 1} exactly once")
    total = Fraction(0)
    for n, part in enumerate(parts):
        what = f"{MANIFEST}.parts[{n}] ({part.get('file')})"
        name = part.get("file")
        if not isinstance(name, str) or "/" in name or "\\" in name or name.startswith("."):
            raise _Invalid(f"{what}.file: a file name in the proof directory")
        try:
            vipr = read((directory / name).read_text())
        except FileNotFoundError:
            raise _Invalid(f"{what}: no such file") from None
        except ViprError as e:
            raise _Invalid(f"{what}: not VIPR 1.0: {e}") from None
        try:
            sub = restrict(problem, part["vehicles"])
        except ContractError as e:
            raise _Invalid(f"{what}.{e}") from None
        milp = model(sub)
        if milp.infeasible:
            raise _Invalid(f"{what}: the problem of these vehicles has no model ({milp.infeasible})")
        _same_model(vipr, from_linear(milp.linear)[0], what)
        try:
            check_vipr(vipr)
        except ViprError as e:
            raise _Invalid(f"{what}: {e}") from None
        if vipr.rtp[0] != "range" or vipr.rtp[1] is None:
            raise _Invalid(f"{what}: proves no lower bound (RTP {' '.join(map(str, vipr.rtp))})")
        claimed = _fraction(part.get("lower_bound"), f"{what}.lower_bound")
        if claimed > vipr.rtp[1]:
            raise _Invalid(f"{what}.lower_bound: claims {fmt(claimed)}, the file proves only {fmt(vipr.rtp[1])}")
        total += vipr.rtp[1]
    claimed = _fraction(manifest.get("lower_bound"), f"{MANIFEST}.lower_bound")
    if claimed > total:
        raise _Invalid(f"{MANIFEST}.lower_bound: claims {fmt(claimed)}, the parts prove only {fmt(total)}")
    plan_name = manifest.get("plan")
    if not isinstance(plan_name, str) or "/" in plan_name:
        raise _Invalid(f"{MANIFEST}.plan: a file name in the proof directory")
    try:
        plan = plan_from_dict(json.loads((directory / plan_name).read_text()), problem)
    except (FileNotFoundError, json.JSONDecodeError, ContractError) as e:
        raise _Invalid(f"{plan_name}: {e}") from None
    feas = check(problem, plan)
    if not feas.feasible:
        raise _Invalid(f"{plan_name}: the plan is not exactly feasible ({feas.violations[0].describe()})")
    upper = _fraction(manifest.get("upper_bound"), f"{MANIFEST}.upper_bound")
    if upper != feas.cost:
        raise _Invalid(f"{MANIFEST}.upper_bound: {fmt(upper)} is not the plan's exact cost {fmt(feas.cost)}")
    if claimed > upper:
        raise _Invalid(f"{MANIFEST}.lower_bound: {fmt(claimed)} above the plan's cost {fmt(upper)}")
    return claimed, upper, len(parts)


def check_proof(directory, problem: Problem) -> ProofCheck:
    """Re-check the proof in `directory` against `problem` (module docstring); never raises
    for a bad proof: the answer says why it is not valid."""
    t0 = time.perf_counter()
    try:
        lower, upper, n = _check(Path(directory), problem)
    except _Invalid as e:
        return ProofCheck(False, str(e), seconds=time.perf_counter() - t0)
    return ProofCheck(True, None, lower, upper, n, time.perf_counter() - t0)
