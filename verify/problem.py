"""The contract between the JAX core and the verifier: `Problem` and `Plan` as plain data.

A `Problem` is ONE scenario instance of the chapter-3 mixed-integer program (thesis
3.11-3.39; docs/models.md): vehicles with their limits, the horizon, static boxes, pop-ups
with reveal steps, moving intruder boxes per step (already predicted and inflated), the
formation, separation minima and cost weights. A `Plan` holds per vehicle the states and
controls per step, plus the discrete choices when known.

JSON carries a `schema_version`. Loading validates every field and raises
`ContractError` whose message starts with the field path, e.g.
``vehicles[1].v_max: must be > 0, got -3``. Nothing is unpickled or evaluated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .kinematics import hgon

SCHEMA_VERSION = 1
FORMATION_MODES = ("fixed", "released")


class ContractError(ValueError):
    """Invalid Problem/Plan data; `path` names the offending field."""

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@dataclass(frozen=True)
class Box:
    """Axis-aligned no-fly box. lo, hi: (dim,) m, lo < hi."""

    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True)
class PopUp:
    """A box that exists from `reveal_step` on (pop-up threat). lo, hi: (dim,) m."""

    lo: np.ndarray
    hi: np.ndarray
    reveal_step: int


@dataclass(frozen=True)
class MovingBox:
    """An intruder's predicted box per step (thesis 3.34).

    center: (T+1, dim) m predicted centre; half_size: (T+1, dim) m, the separation
    minimum plus 2 sigma of the predicted position; until: the last step the box counts
    (None: every step), e.g. the end of the look-ahead beyond which a prediction is too
    uncertain to plan against.
    """

    center: np.ndarray
    half_size: np.ndarray
    until: int | None = None


@dataclass(frozen=True)
class Vehicle:
    """One UAV (thesis 3.11-3.33). Speeds in m/s, forces in N, positions in m.

    initial_state: (2*dim,) [p, v]; goal: (dim,); waypoints: (W, dim).
    Horizontal limits are H-gons with `n_faces` faces (thesis 3.30, 3.33).
    """

    initial_state: np.ndarray
    goal: np.ndarray
    mass: float
    v_max: float
    f_max: float
    v_min: float = 0.0
    vz_min: float = -5.0
    vz_max: float = 5.0
    fz_min: float = -20.0
    fz_max: float = 20.0
    damping: float = 0.0
    n_faces: int = 16
    goal_tolerance: float = 5.0
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass(frozen=True)
class Formation:
    """Offsets of every vehicle from vehicle 0 (the leader), (C, dim) m (thesis 3.3.1).

    Held as |p_c - p_0 - offset_c| <= tolerance (m) per axis at every step 1..T.
    mode "fixed": held at every step (thesis scenario 2); "released": not held at
    `release_steps`, the steps at which a danger is sensed (scenario 1; the planner that
    builds the Problem decides them from its intrusion detection).
    """

    offsets: np.ndarray
    mode: str = "fixed"
    tolerance: float = 1.0
    release_steps: tuple[int, ...] = ()


@dataclass(frozen=True)
class Problem:
    """One scenario instance of the plan's MILP. See the module docstring."""

    dim: int
    dt: float
    horizon: int
    position_min: np.ndarray
    position_max: np.ndarray
    vehicles: tuple[Vehicle, ...]
    static_boxes: tuple[Box, ...] = ()
    popups: tuple[PopUp, ...] = ()
    moving_boxes: tuple[MovingBox, ...] = ()
    vehicle_separation: float = 10.0
    corner_margin: float = 0.0
    fuel_weight: float = 1e-4
    formation: Formation | None = None

    @property
    def n_boxes(self) -> int:
        """Boxes in the order plans index them: static, pop-ups, moving."""
        return len(self.static_boxes) + len(self.popups) + len(self.moving_boxes)


@dataclass(frozen=True)
class Plan:
    """A plan for every vehicle of a Problem.

    states: (C, T+1, 2*dim) [p m, v m/s]; controls: (C, T, dim) N.
    arrival_step: (C,) int, or None when unknown.
    active_face: (C, n_boxes, T+1) int in [0, 2*dim): the face of each box (static,
    pop-ups, moving, in that order) the vehicle stays outside of; face 2k is below `lo`
    on axis k, 2k+1 above `hi`. None when unknown.
    """

    states: np.ndarray
    controls: np.ndarray
    arrival_step: np.ndarray | None = None
    active_face: np.ndarray | None = None


# ---------------------------------------------------------------- validation helpers


def _get(d: Any, key: str, path: str, default: Any = ...):
    if not isinstance(d, dict):
        raise ContractError(path, f"must be an object, got {type(d).__name__}")
    if key not in d:
        if default is ...:
            raise ContractError(f"{path}.{key}" if path else key, "is required")
        return default
    return d[key]


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _number(value: Any, path: str, *, gt=None, ge=None, integer=False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ContractError(path, f"must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ContractError(path, f"must be finite, got {value!r}")
    if integer and int(value) != value:
        raise ContractError(path, f"must be an integer, got {value!r}")
    if gt is not None and not value > gt:
        raise ContractError(path, f"must be > {gt:g}, got {value:g}")
    if ge is not None and not value >= ge:
        raise ContractError(path, f"must be >= {ge:g}, got {value:g}")
    return int(value) if integer else float(value)


def _array(value: Any, path: str, shape: tuple, dtype=float) -> np.ndarray:
    """A finite array of the given shape; None in `shape` matches any length."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise ContractError(path, "must be an array of numbers") from None
    if arr.size == 0 and len(shape) == 2 and shape[1] is not None:
        arr = arr.reshape(0, shape[1])  # JSON writes an empty (0, dim) array as []
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ContractError(path, f"must have shape {want}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ContractError(path, "must be finite")
    return arr


def _box_faces(lo: np.ndarray, hi: np.ndarray, path: str) -> None:
    bad = np.flatnonzero(~(lo < hi))
    if bad.size:
        k = int(bad[0])
        raise ContractError(f"{path}.lo", f"must be < hi on axis {k}, got {lo[k]:g} >= {hi[k]:g}")


def _inside(point: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(np.all(point > lo) and np.all(point < hi))


def _check_header(d: Any, kind: str) -> None:
    """The schema version, and the kind of document when it says."""
    version = _get(d, "schema_version", "")
    if version != SCHEMA_VERSION:
        raise ContractError("schema_version", f"must be {SCHEMA_VERSION}, got {version!r}")
    if d.get("kind", kind) != kind:
        raise ContractError("kind", f"must be {kind!r}, got {d['kind']!r}")


# ---------------------------------------------------------------- Problem <-> dict


def _vehicle_from_dict(d: dict, path: str, dim: int) -> Vehicle:
    v = Vehicle(
        initial_state=_array(_get(d, "initial_state", path), _join(path, "initial_state"), (2 * dim,)),
        goal=_array(_get(d, "goal", path), _join(path, "goal"), (dim,)),
        mass=_number(_get(d, "mass", path), _join(path, "mass"), gt=0),
        v_max=_number(_get(d, "v_max", path), _join(path, "v_max"), gt=0),
        f_max=_number(_get(d, "f_max", path), _join(path, "f_max"), gt=0),
        v_min=_number(_get(d, "v_min", path, 0.0), _join(path, "v_min"), ge=0),
        vz_min=_number(_get(d, "vz_min", path, -5.0), _join(path, "vz_min")),
        vz_max=_number(_get(d, "vz_max", path, 5.0), _join(path, "vz_max")),
        fz_min=_number(_get(d, "fz_min", path, -20.0), _join(path, "fz_min")),
        fz_max=_number(_get(d, "fz_max", path, 20.0), _join(path, "fz_max")),
        damping=_number(_get(d, "damping", path, 0.0), _join(path, "damping"), ge=0),
        n_faces=_number(_get(d, "n_faces", path, 16), _join(path, "n_faces"), ge=3, integer=True),
        goal_tolerance=_number(_get(d, "goal_tolerance", path, 5.0), _join(path, "goal_tolerance"), gt=0),
        waypoints=_array(_get(d, "waypoints", path, np.zeros((0, dim))), _join(path, "waypoints"), (None, dim)),
    )
    if v.v_min > v.v_max:
        raise ContractError(_join(path, "v_min"), f"must be <= v_max ({v.v_max:g}), got {v.v_min:g}")
    if v.vz_min > v.vz_max:
        raise ContractError(_join(path, "vz_min"), f"must be <= vz_max ({v.vz_max:g}), got {v.vz_min:g}")
    if v.fz_min > v.fz_max:
        raise ContractError(_join(path, "fz_min"), f"must be <= fz_max ({v.fz_max:g}), got {v.fz_min:g}")
    horizontal = v.initial_state[dim : dim + 2]  # the speed set is the H-gon (3.30): its corners pass v_max
    if float(np.max(hgon(v.n_faces) @ horizontal)) > v.v_max * (1 + 1e-9):
        raise ContractError(_join(path, "initial_state"), f"horizontal speed {float(np.hypot(*horizontal)):g} m/s "
                            f"exceeds v_max {v.v_max:g} (outside the speed {v.n_faces}-gon)")
    return v


def problem_from_dict(d: Any) -> Problem:
    """Validate a JSON-like dict and build a Problem; raises ContractError naming the field."""
    _check_header(d, "problem")
    dim = _number(_get(d, "dim", ""), "dim", integer=True)
    if dim not in (2, 3):
        raise ContractError("dim", f"must be 2 or 3, got {dim}")
    horizon = _number(_get(d, "horizon", ""), "horizon", ge=1, integer=True)
    pmin = _array(_get(d, "position_min", ""), "position_min", (dim,))
    pmax = _array(_get(d, "position_max", ""), "position_max", (dim,))
    _box_faces(pmin, pmax, "position")

    raw_vehicles = _get(d, "vehicles", "")
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        raise ContractError("vehicles", "must be a non-empty list")
    vehicles = tuple(_vehicle_from_dict(v, f"vehicles[{i}]", dim) for i, v in enumerate(raw_vehicles))

    def boxes(key):
        raw = _get(d, key, "", [])
        if not isinstance(raw, list):
            raise ContractError(key, "must be a list")
        return raw

    static = []
    for i, b in enumerate(boxes("static_boxes")):
        p = f"static_boxes[{i}]"
        lo, hi = (_array(_get(b, k, p), f"{p}.{k}", (dim,)) for k in ("lo", "hi"))
        _box_faces(lo, hi, p)
        static.append(Box(lo, hi))
    popups = []
    for i, b in enumerate(boxes("popups")):
        p = f"popups[{i}]"
        lo, hi = (_array(_get(b, k, p), f"{p}.{k}", (dim,)) for k in ("lo", "hi"))
        _box_faces(lo, hi, p)
        reveal = _number(_get(b, "reveal_step", p), f"{p}.reveal_step", ge=0, integer=True)
        popups.append(PopUp(lo, hi, reveal))
    moving = []
    for i, b in enumerate(boxes("moving_boxes")):
        p = f"moving_boxes[{i}]"
        center = _array(_get(b, "center", p), f"{p}.center", (horizon + 1, dim))
        half = _array(_get(b, "half_size", p), f"{p}.half_size", (horizon + 1, dim))
        if np.any(half <= 0):
            raise ContractError(f"{p}.half_size", "must be > 0 everywhere")
        until = b.get("until")
        if until is not None:
            until = _number(until, f"{p}.until", ge=0, integer=True)
            if until > horizon:
                raise ContractError(f"{p}.until", f"must be <= horizon = {horizon}, got {until}")
        moving.append(MovingBox(center, half, until))

    formation = None
    raw_formation = d.get("formation")
    if raw_formation is not None:
        offsets = _array(_get(raw_formation, "offsets", "formation"), "formation.offsets", (len(vehicles), dim))
        if np.any(offsets[0] != 0):
            raise ContractError("formation.offsets", "row 0 (the leader) must be zero")
        mode = _get(raw_formation, "mode", "formation", "fixed")
        if mode not in FORMATION_MODES:
            raise ContractError("formation.mode", f"must be one of {FORMATION_MODES}, got {mode!r}")
        tolerance = _number(_get(raw_formation, "tolerance", "formation", 1.0), "formation.tolerance", ge=0)
        release = _array(_get(raw_formation, "release_steps", "formation", []), "formation.release_steps",
                         (None,), dtype=np.int64)
        if np.any((release < 0) | (release > horizon)):
            raise ContractError("formation.release_steps", f"must lie in [0, {horizon}]")
        if release.size and mode != "released":
            raise ContractError("formation.release_steps", f"only apply with mode 'released', got mode {mode!r}")
        formation = Formation(offsets, mode, tolerance, tuple(int(t) for t in release))

    problem = Problem(
        dim=dim,
        dt=_number(_get(d, "dt", ""), "dt", gt=0),
        horizon=horizon,
        position_min=pmin,
        position_max=pmax,
        vehicles=vehicles,
        static_boxes=tuple(static),
        popups=tuple(popups),
        moving_boxes=tuple(moving),
        vehicle_separation=_number(d.get("vehicle_separation", 10.0), "vehicle_separation", ge=0),
        corner_margin=_number(d.get("corner_margin", 0.0), "corner_margin", ge=0),
        fuel_weight=_number(d.get("fuel_weight", 1e-4), "fuel_weight", ge=0),
        formation=formation,
    )
    check_problem(problem)
    return problem


def check_problem(problem: Problem) -> None:
    """Cross-field checks: starts and goals inside the airspace, no start inside a box."""
    dim = problem.dim
    for i, v in enumerate(problem.vehicles):
        start = v.initial_state[:dim]
        for name, point in (("initial_state", start), ("goal", v.goal)):
            if np.any(point < problem.position_min) or np.any(point > problem.position_max):
                raise ContractError(f"vehicles[{i}].{name}", "lies outside position_min..position_max")
        for j, b in enumerate(problem.static_boxes):
            if _inside(start, b.lo, b.hi):
                raise ContractError(f"vehicles[{i}].initial_state", f"starts inside static_boxes[{j}]")
            if _inside(v.goal, b.lo, b.hi):
                raise ContractError(f"vehicles[{i}].goal", f"lies inside static_boxes[{j}]")
        for j, b in enumerate(problem.popups):
            if b.reveal_step == 0 and _inside(start, b.lo, b.hi):
                raise ContractError(f"vehicles[{i}].initial_state", f"starts inside popups[{j}]")


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def problem_to_dict(problem: Problem) -> dict:
    """A JSON-ready dict (floats keep their exact binary value through repr)."""
    vehicles = []
    for v in problem.vehicles:
        vehicles.append({k: _plain(getattr(v, k)) for k in Vehicle.__dataclass_fields__})
    out = {
        "schema_version": SCHEMA_VERSION,
        "kind": "problem",
        "dim": problem.dim,
        "dt": problem.dt,
        "horizon": problem.horizon,
        "position_min": _plain(problem.position_min),
        "position_max": _plain(problem.position_max),
        "vehicles": vehicles,
        "static_boxes": [{"lo": _plain(b.lo), "hi": _plain(b.hi)} for b in problem.static_boxes],
        "popups": [
            {"lo": _plain(b.lo), "hi": _plain(b.hi), "reveal_step": b.reveal_step} for b in problem.popups
        ],
        "moving_boxes": [
            {"center": _plain(b.center), "half_size": _plain(b.half_size),
             **({} if b.until is None else {"until": b.until})} for b in problem.moving_boxes
        ],
        "vehicle_separation": problem.vehicle_separation,
        "corner_margin": problem.corner_margin,
        "fuel_weight": problem.fuel_weight,
    }
    if problem.formation is not None:
        f = problem.formation
        out["formation"] = {"offsets": _plain(f.offsets), "mode": f.mode, "tolerance": f.tolerance,
                            "release_steps": list(f.release_steps)}
    return out


# ---------------------------------------------------------------- Plan <-> dict


def plan_from_dict(d: Any, problem: Problem | None = None) -> Plan:
    """Validate a JSON-like dict into a Plan; with `problem`, shapes are checked against it."""
    _check_header(d, "plan")
    states = _array(_get(d, "states", ""), "states", (None, None, None))
    n_vehicles, n_steps1, n_state = states.shape
    if n_state not in (4, 6):
        raise ContractError("states", f"last axis must be 4 (2-D) or 6 (3-D), got {n_state}")
    dim = n_state // 2
    controls = _array(_get(d, "controls", ""), "controls", (n_vehicles, n_steps1 - 1, dim))
    arrival = d.get("arrival_step")
    if arrival is not None:
        arrival = _array(arrival, "arrival_step", (n_vehicles,), dtype=np.int64)
        if np.any((arrival < 0) | (arrival >= n_steps1)):
            raise ContractError("arrival_step", f"must lie in [0, {n_steps1 - 1}]")
    face = d.get("active_face")
    if face is not None:
        if np.asarray(face).shape == (n_vehicles, 0):  # no boxes: JSON's [[], ...] lost the step axis
            face = np.zeros((n_vehicles, 0, n_steps1), np.int64)
        face = _array(face, "active_face", (n_vehicles, None, n_steps1), dtype=np.int64)
        if np.any((face < 0) | (face >= 2 * dim)):
            raise ContractError("active_face", f"must lie in [0, {2 * dim - 1}]")
    plan = Plan(states, controls, arrival, face)
    if problem is not None:
        check_plan(plan, problem)
    return plan


def restrict(problem: Problem, vehicles) -> Problem:
    """The problem of a subset of its vehicles: their own constraints, the separations among
    them, the formation only when all stay. Dropping constraints makes it a relaxation: the
    sum of the subsets' optima over a partition of the vehicles bounds the optimum below."""
    vehicles = [int(c) for c in vehicles]
    if not vehicles or len(set(vehicles)) != len(vehicles) or not all(0 <= c < len(problem.vehicles) for c in vehicles):
        raise ContractError(f"vehicles: a nonempty set of distinct indices below {len(problem.vehicles)}, got {vehicles}")
    keep = vehicles == list(range(len(problem.vehicles)))
    return dataclasses.replace(problem, vehicles=tuple(problem.vehicles[c] for c in vehicles),
                               formation=problem.formation if keep else None)


def restrict_plan(plan: Plan, vehicles) -> Plan:
    """The plan of a subset of its vehicles (`restrict`)."""
    idx = [int(c) for c in vehicles]
    return Plan(plan.states[idx], plan.controls[idx], None if plan.arrival_step is None else plan.arrival_step[idx],
                None if plan.active_face is None else plan.active_face[idx])


def validate(problem: Problem, plan: Plan | None = None) -> None:
    """Every check that loading JSON makes, for objects built in Python: raises
    ContractError naming the field (a round trip through the JSON form)."""
    checked = problem_from_dict(problem_to_dict(problem))
    if plan is not None:
        plan_from_dict(plan_to_dict(plan), checked)


def check_plan(plan: Plan, problem: Problem) -> None:
    """Shapes of a plan against its problem."""
    if not isinstance(plan, Plan):
        raise ContractError("plan", f"must be a verify.Plan, got {type(plan).__name__} (did the solve find none?)")
    want = (len(problem.vehicles), problem.horizon + 1, 2 * problem.dim)
    if plan.states.shape != want:
        raise ContractError("states", f"must have shape {want} for this problem, got {plan.states.shape}")
    want = (len(problem.vehicles), problem.horizon, problem.dim)
    if plan.controls.shape != want:
        raise ContractError("controls", f"must have shape {want} for this problem, got {plan.controls.shape}")
    if plan.active_face is not None and plan.active_face.shape[1] != problem.n_boxes:
        raise ContractError(
            "active_face", f"axis 1 must count the problem's {problem.n_boxes} boxes, got {plan.active_face.shape[1]}"
        )


def plan_to_dict(plan: Plan) -> dict:
    out = {
        "schema_version": SCHEMA_VERSION,
        "kind": "plan",
        "states": _plain(np.asarray(plan.states, dtype=float)),
        "controls": _plain(np.asarray(plan.controls, dtype=float)),
    }
    if plan.arrival_step is not None:
        out["arrival_step"] = _plain(np.asarray(plan.arrival_step, dtype=np.int64))
    if plan.active_face is not None:
        out["active_face"] = _plain(np.asarray(plan.active_face, dtype=np.int64))
    return out


# ---------------------------------------------------------------- files


def write_atomic(path: str | os.PathLike, write) -> None:
    """Call `write(binary_file)` on a temporary file beside `path`, then rename it onto
    `path`: readers see the old file or the whole new one, never half of it."""
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp's 0600 is for secrets, not results
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """JSON (no NaN or inf) written with `write_atomic`."""
    write_atomic(path, lambda f: f.write(json.dumps(obj, allow_nan=False).encode()))


def _read_json(path: str | os.PathLike) -> Any:
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise ContractError(os.fspath(path), f"is not valid JSON ({e.msg} at line {e.lineno})") from None
    except OSError as e:
        raise ContractError(os.fspath(path), f"cannot be read ({e.strerror})") from None


def save_problem(path, problem: Problem) -> None:
    write_json_atomic(path, problem_to_dict(problem))


def load_problem(path) -> Problem:
    return problem_from_dict(_read_json(path))


def save_plan(path, plan: Plan) -> None:
    write_json_atomic(path, plan_to_dict(plan))


def load_plan(path, problem: Problem | None = None) -> Plan:
    return plan_from_dict(_read_json(path), problem)


def load_bundle(path) -> tuple[Problem, Plan]:
    """A bundle file: {"schema_version", "kind": "bundle", "problem": {...}, "plan": {...}}."""
    d = _read_json(path)
    _check_header(d, "bundle")
    problem = _nested(lambda: problem_from_dict(_get(d, "problem", "")), "problem")
    plan = _nested(lambda: plan_from_dict(_get(d, "plan", ""), problem), "plan")
    return problem, plan


def save_bundle(path, problem: Problem, plan: Plan) -> None:
    write_json_atomic(path, {"schema_version": SCHEMA_VERSION, "kind": "bundle",
                             "problem": problem_to_dict(problem), "plan": plan_to_dict(plan)})


def _nested(load, prefix: str):
    """Run `load`, naming fields inside the bundle as `prefix.field`."""
    try:
        return load()
    except ContractError as e:
        path = e.path if e.path.startswith(prefix) else f"{prefix}.{e.path}"
        raise ContractError(path, e.reason) from None
