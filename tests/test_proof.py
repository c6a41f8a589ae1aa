"""VIPR proofs: the checker against hand-built certificates, proofs of optimal plans against
the brute-force optimum, and tampering — every mutation of many proofs must be caught."""

import dataclasses
import io
import json
import random
import re
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
from test_verify import CROSSING_PAIR, ONE_BOX, SMALL, brute_force, problem, vehicle

import verify
from verify import vipr
from verify.instances import crossing
from verify.proof import ProofLimits, prove

EXACT = ProofLimits(gap=0.0, time_limit=60.0)


def check_text(text: str):
    """None when valid, else the checker's reason."""
    try:
        vipr.check(vipr.read(text))
    except vipr.ViprError as e:
        return str(e)
    return None


# ---------------------------------------------------------------- hand-built certificates

HEADER = "VER 1.0\nVAR 2\nx y\nINT 2\n0 1\nOBJ min\n2 0 1 1 1\n"
# min x + y, 2x + 2y >= 1, 0 <= x, y <= 3, integers: the LP bound is 1/2, the optimum 1
ROUNDING = HEADER + """CON 5 4
x_lo G 0 1 0 1
x_hi L 3 1 0 1
y_lo G 0 1 1 1
y_hi L 3 1 1 1
C1 G 1 2 0 2 1 2
RTP range 1 1
SOL 1
best 1 0 1
DER 2
half G 1/2 OBJ { lin 1 4 1/2 } -1
one G 1 OBJ { rnd 1 5 1 } -1
"""
# x binary, 2x = 1: infeasible, by branching on x with a Farkas combination in each branch
BRANCHING = """VER 1.0
VAR 1
x
INT 1
0
OBJ min
1 0 1
CON 3 2
x_lo G 0 1 0 1
x_hi L 1 1 0 1
C1 E 1 1 0 2
RTP infeas
SOL 0
DER 5
down L 0 1 0 1 { asm } -1
no_down G 1/2 0 { lin 2 2 1/2 3 -1 } -1
up G 1 1 0 1 { asm } -1
no_up G 1/2 0 { lin 2 2 -1/2 5 1 } -1
none G 1/2 0 { uns 4 3 6 5 } -1
"""


def test_hand_built_certificates_check_and_their_mistakes_do_not():
    assert check_text(ROUNDING) is None
    assert check_text(BRANCHING) is None
    wrong = {
        "lin where only rounding proves it": ROUNDING.replace("{ rnd 1 5 1 }", "{ lin 1 5 1 }"),
        "a bound above the optimum": ROUNDING.replace("RTP range 1 1", "RTP range 2 2"),
        "a solution that is not feasible": ROUNDING.replace("best 1 0 1", "best 0"),
        "an unsuitable combination": ROUNDING.replace("{ lin 1 4 1/2 }", "{ lin 1 4 -1/2 }"),
        "a gap between the branches": BRANCHING.replace("up G 1 1 0 1", "up G 2 1 0 1"),
        "an assumption left open": BRANCHING.replace("{ uns 4 3 6 5 }", "{ lin 1 4 1 }"),
        "a reference forward": BRANCHING.replace("{ uns 4 3 6 5 }", "{ uns 4 3 7 5 }"),
        "a count that does not match": BRANCHING.replace("DER 5", "DER 6"),
        "no VER line": BRANCHING.replace("VER 1.0\n", ""),
        "a last use before a later reference": BRANCHING.replace("{ asm } -1\nno_down", "{ asm } 3\nno_down"),
    }
    for why, text in wrong.items():
        assert check_text(text) is not None, why


# ---------------------------------------------------------------- proofs of plans


def optimal_plan(p):
    sol = verify.solve(verify.build(p), verify.Limits(gap=0.0, time_limit=60.0))
    plan, why = verify.repair(p, sol.plan)
    assert plan is not None and verify.check(p, plan).feasible, why
    return plan


def every_family():
    """A waypoint, a pop-up and a minimum speed; a fixed formation of two."""
    v = dataclasses.replace(SMALL.vehicles[0], waypoints=np.array([[50.0, -25.0]]), v_min=3.0)
    visits = dataclasses.replace(SMALL, vehicles=(v,),
                                 popups=(verify.PopUp(np.array([45.0, -5.0]), np.array([55.0, 5.0]), 3),))
    a, b = vehicle((0, 0), (10, 0), (60, 0)), vehicle((0, 20), (10, 0), (60, 20))
    formation = problem([a, b], 7, boxes=[((20, 30), (40, 50))],
                        formation=verify.Formation(np.array([[0.0, 0], [0, 20]]), "fixed", 0.5))
    return [visits, formation]


@pytest.fixture(scope="module")
def proofs(tmp_path_factory):
    """(problem, plan, directory) of proofs: one box, a coupled pair (decomposed and not),
    1-UAV reference instances with the intruder, and every other constraint family."""
    out = []
    small = [crossing(s, n_vehicles=1, n_boxes=3) for s in (1, 2)]
    for n, (p, decompose) in enumerate([(ONE_BOX, True), (CROSSING_PAIR, True), (CROSSING_PAIR, False),
                                         *[(q, True) for q in small + every_family()]]):
        plan = optimal_plan(p)
        d = tmp_path_factory.mktemp(f"proof{n}")
        prove(p, plan, d, dataclasses.replace(EXACT, decompose=decompose))
        out.append((p, plan, d))
    return out


def test_proofs_of_optimal_plans_check_valid_and_bound_the_brute_force_optimum(proofs):
    for p, _, d in proofs[:3]:
        result = verify.check_proof(d, p)
        assert result.valid, result.reason
        reference = brute_force(p)
        assert float(result.lower_bound) <= reference + 1e-9  # a lower bound, by an independent reference
        assert float(result.upper_bound) == pytest.approx(reference, abs=1e-3)
    coupled = verify.check_proof(proofs[2][2], proofs[2][0])
    assert float(coupled.lower_bound) == pytest.approx(brute_force(CROSSING_PAIR), abs=1e-6)  # gap 0: tight
    one_box = verify.check_proof(proofs[0][2], ONE_BOX)
    assert float(one_box.lower_bound) == pytest.approx(brute_force(ONE_BOX), abs=1e-6)


def test_exact_proofs_close_on_the_optimum_of_every_constraint_family(proofs):
    for p, plan, d in proofs[2:]:  # one tree each (a formation is never split)
        result = verify.check_proof(d, p)
        assert result.valid, result.reason
        optimum = verify.solve(verify.build(p), verify.Limits(gap=0.0, time_limit=60.0)).objective
        assert float(result.lower_bound) == pytest.approx(optimum, abs=1e-6)
        assert result.parts == 1


def test_a_claim_above_the_proven_bound_is_rejected(proofs, tmp_path):
    p, _, d = proofs[0]
    manifest = json.loads((d / "proof.json").read_text())
    for where in ("manifest", "part", "rtp"):
        e = tmp_path / where
        e.mkdir()
        for f in d.iterdir():
            (e / f.name).write_text(f.read_text())
        bound = Fraction(manifest["lower_bound"]) + Fraction(1, 10**9)
        if where == "manifest":
            (e / "proof.json").write_text(json.dumps({**manifest, "lower_bound": str(bound)}))
        elif where == "part":
            parts = [{**manifest["parts"][0], "lower_bound": str(bound)}]
            (e / "proof.json").write_text(json.dumps({**manifest, "parts": parts}))
        else:
            text = (e / "part-0.vipr").read_text()
            text = re.sub(r"RTP range (\S+) inf", lambda m: f"RTP range {vipr.fmt(Fraction(m[1]) + Fraction(1, 10**9))} inf",
                          text)
            (e / "part-0.vipr").write_text(text)
        result = verify.check_proof(e, p)
        assert not result.valid, where
        assert "prove" in result.reason or "claims" in result.reason


def _mutants(v: vipr.Vipr, rng: random.Random):
    """(kind, mutated copy) for every kind of tampering that applies to this proof."""
    m = len(v.constraints)
    leaves = [k for k, d in enumerate(v.derived) if d.kind == "lin" and not d.constraint.absurd()]
    farkas = [k for k, d in enumerate(v.derived) if d.kind == "lin" and d.constraint.absurd()]
    branches = [k for k, d in enumerate(v.derived) if d.kind == "asm" and d.constraint.sense == "G"]
    bounds = [k for k, d in enumerate(v.derived) if d.kind in ("lin", "uns") and not d.constraint.absurd()]

    def copy():
        return dataclasses.replace(v, derived=[dataclasses.replace(d, constraint=dataclasses.replace(d.constraint))
                                               for d in v.derived])

    def multiplier(k):
        w = copy()
        d = w.derived[k]
        i = rng.randrange(len(d.data))
        data = list(d.data)
        data[i] = (data[i][0], data[i][1] * (1 + Fraction(1, 10**6)))
        w.derived[k] = dataclasses.replace(d, data=tuple(data))
        return w

    for _ in range(2):
        if leaves:
            yield "multiplier", multiplier(rng.choice(leaves))
        if farkas:
            yield "farkas ray", multiplier(rng.choice(farkas))
        if leaves:
            w = copy()
            del w.derived[rng.choice(leaves)]
            yield "leaf removed", w
        if branches:
            w = copy()
            k = rng.choice(branches)
            w.derived[k].constraint.rhs = Fraction(2)
            yield "branching gap", w
        if bounds:
            w = copy()
            k = rng.choice(bounds)
            w.derived[k].constraint.rhs += Fraction(1, 10**9)
            yield "bound + 1e-9", w
    w = copy()
    w.rtp = ("range", v.rtp[1] + Fraction(1, 10**9), None)
    yield "rtp + 1e-9", w
    assert m == len(v.constraints)


def test_every_tampering_of_every_proof_is_caught(proofs):
    rng = random.Random(0)
    seen = set()
    for p, _, d in proofs:
        for f in sorted(d.glob("part-*.vipr")):
            v = vipr.read(f.read_text())
            vipr.check(v)
            for kind, w in _mutants(v, rng):
                seen.add(kind)
                with pytest.raises(vipr.ViprError):
                    vipr.check(w)
    assert seen == {"multiplier", "farkas ray", "leaf removed", "branching gap", "bound + 1e-9", "rtp + 1e-9"}


def test_a_proof_of_another_problem_or_plan_is_rejected(proofs, tmp_path):
    p, plan, d = proofs[3]
    moved = dataclasses.replace(p, static_boxes=p.static_boxes[:1])
    result = verify.check_proof(d, moved)
    assert not result.valid and "differs from the problem's model" in result.reason
    # the manifest must cover every vehicle once, and each part's file must be its vehicles' model
    pair_p, _, pair_d = proofs[1]
    manifest = json.loads((pair_d / "proof.json").read_text())
    for name, parts in {"missing": manifest["parts"][:1], "twice": [manifest["parts"][0]] * 2,
                        "swapped": [{**manifest["parts"][0], "vehicles": [1]}, {**manifest["parts"][1], "vehicles": [0]}]
                        }.items():
        e = tmp_path / name
        e.mkdir()
        for f in pair_d.iterdir():
            (e / f.name).write_text(f.read_text())
        (e / "proof.json").write_text(json.dumps({**manifest, "parts": parts}))
        result = verify.check_proof(e, pair_p)
        assert not result.valid, name
    # a plan that is not the one costed, or not feasible
    e = tmp_path / "plan"
    e.mkdir()
    for f in d.iterdir():
        (e / f.name).write_text(f.read_text())
    bad = verify.plan_to_dict(dataclasses.replace(plan, controls=plan.controls * 1.5))
    (e / "plan.json").write_text(json.dumps(bad))
    assert not verify.check_proof(e, p).valid


def test_the_writer_follows_the_grammar_and_reads_back(proofs):
    """Each line of the written file against the spec's grammar, written out here."""
    rat = r"-?\d+(/\d+)?"
    terms = rf"(OBJ|\d+( \d+ {rat})*)"
    con = rf"\S+ [ELG] {rat} {terms}"
    reason = rf"\{{ (asm|sol|(lin|rnd) \d+( \d+ {rat})*|uns \d+ \d+ \d+ \d+) \}}"
    _, _, d = proofs[1]
    text = (d / "part-0.vipr").read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("%")]
    assert lines[0] == "VER 1.0"
    n = int(re.fullmatch(r"VAR (\d+)", lines[1])[1])
    i = 2 + n
    k = int(re.fullmatch(r"INT (\d+)", lines[i])[1])
    assert re.fullmatch(r"\d+( \d+)*", lines[i + 1]) and len(lines[i + 1].split()) == k
    assert lines[i + 2] == "OBJ min" and re.fullmatch(rf"\d+( \d+ {rat})*", lines[i + 3])
    m, b = map(int, re.fullmatch(r"CON (\d+) (\d+)", lines[i + 4]).groups())
    i += 5
    assert all(re.fullmatch(con, ln) for ln in lines[i : i + m])
    assert all(ln.split()[3] == "1" for ln in lines[i : i + b])  # bounds: one variable each
    i += m
    assert re.fullmatch(rf"RTP range {rat} (inf|{rat})", lines[i]) and lines[i + 1] == "SOL 0"
    dcount = int(re.fullmatch(r"DER (\d+)", lines[i + 2])[1])
    der = lines[i + 3 :]
    assert len(der) == dcount and all(re.fullmatch(rf"{con} {reason} -?\d+", ln) for ln in der)
    v = vipr.read(text)
    out = io.StringIO()
    vipr.write(v, out)
    assert vipr.read(out.getvalue()) == v


def test_the_checker_runs_without_any_solver(proofs):
    p, _, d = proofs[1]
    path = d.parent / "pair.problem.json"
    verify.save_problem(path, p)
    code = ("import sys; sys.modules['pyscipopt'] = None\n"
            "import verify\n"
            f"r = verify.check_proof({str(d)!r}, verify.load_problem({str(path)!r}))\n"
            "assert r.valid, r.reason\n"
            "assert 'pyscipopt' not in sys.modules or sys.modules['pyscipopt'] is None\n"
            "print(r.describe())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("VALID")


def test_a_model_with_a_free_variable_and_an_infeasible_plan_are_refused(tmp_path):
    plain = verify.model(ONE_BOX, verify.PLAIN)
    with pytest.raises(vipr.ViprError, match="finite bounds"):
        vipr.from_linear(plain.linear)
    controls = np.zeros((1, ONE_BOX.horizon, 2))
    through = verify.Plan(verify.simulate(ONE_BOX, controls).astype(float), controls)  # flies through the box
    with pytest.raises(ValueError, match="plan: not exactly feasible"):
        prove(ONE_BOX, through, tmp_path)


def test_solver_rows_are_the_proofs_rows():
    """`build` hands SCIP the rows of `model`: same names, same coefficients, except that SCIP
    drops coefficients below its epsilon 1e-9 (the H-gon's cos(π/2) = 6e-17); the proofs
    keep them, as the exact check does."""
    p = problem([vehicle((0, 0), (10, 0), (45, 0), v_min=2.0)], 4, boxes=[((10, -6), (32, 6))])
    rows = verify.model(p).linear.rows
    scip = verify.build(p).scip
    conss = scip.getConss()
    assert [c.name for c in conss] == [r.name for r in rows]
    for c, r in zip(conss, rows):
        got = dict(scip.getValsLinear(c))  # keyed by variable name
        assert got == {v.name: a for v, a in r.terms.items() if abs(a) >= 1e-9}
