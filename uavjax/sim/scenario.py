"""Randomised encounters: UAVs crossing an airspace, intruders, no-fly boxes and pop-ups.

`sample(key, cfg, n)` draws n scenarios fully in JAX; scenario i depends only on
(key, i), so any scenario of a run is reproducible from the seed and its index whatever
the batch or chunk size. Counts vary per scenario up to static maxima; the arrays are
padded to the maxima and `*_active` masks say which entries exist.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import VehicleLimits
from .encounter_set import read_encounter_set, routes
from .replay import PLACEMENTS, replay_traffic
from .uncor import PairingDraws, model_ownships, pair

FAMILIES = ("encounter", "replay", "bundle", "uncor", "encounter_set")
FORMATIONS = ("none", "linear", "triangle", "trapezoid")
OWNSHIPS = ("uav", "model")


@dataclass(frozen=True)
class ScenarioConfig:
    """Static settings of a scenario family (changing them may change shapes).

    Airspace: horizontal [-x/2, x/2] × [-y/2, y/2], vertical [0, z] (m). Ranges are
    inclusive (lo, hi) pairs. Intruder motion: straight, turning (constant turn rate) or
    accelerating (constant along-track acceleration), drawn with `motion_probs`; each
    intruder is aimed at a random UAV's nominal path at a time within `encounter_window`
    (fractions of the horizon) with a Gaussian miss distance. `family`: "encounter"
    (sampled so), "replay" (recorded traffic from `recording`, its aircraft split into
    flights at gaps over `flight_gap` s), "bundle" (the scenarios
    of a `bundle` file, e.g. the failures `uavjax falsify` found, replayed as they were)
    or "uncor" (one intruder from the MIT LL encounter model `model_file`, paired with a
    UAV's route and weighted: `uavjax.sim.uncor`; its HMD and VMD proposal bins are one
    side's edges (ft) and their proportions, mirrored; `initial_separation_ft`:
    (horizontal, vertical) ft, an attempt starting closer in both is rejected;
    `max_attempts`: attempts before an encounter is given up, unpaired, weight 0;
    `ownship`: "uav", the UAV's sampled route, or "model", a route sampled from the
    model `ownship_model_file` (`uncor.model_ownship`)) or
    "encounter_set" (the encounters of MIT LL's encounter generation tool in the folder
    `encounter_set`, with their weights: `uavjax.sim.encounter_set`).
    """

    family: str = "encounter"
    dim: int = 3
    horizon: int = 150
    dt: float = 1.0
    airspace: tuple[float, ...] = (2500.0, 2500.0, 300.0)
    n_uavs: tuple[int, int] = (1, 5)
    n_intruders: tuple[int, int] = (0, 8)
    n_boxes: tuple[int, int] = (0, 3)
    n_popups: tuple[int, int] = (0, 2)
    uav_cruise: tuple[float, float] = (15.0, 30.0)
    uav_altitude: tuple[float, float] = (30.0, 120.0)
    intruder_speed: tuple[float, float] = (40.0, 90.0)
    intruder_vertical_speed: float = 3.0
    intruder_turn_rate_deg: float = 3.0
    intruder_accel: float = 1.0
    motion_probs: tuple[float, float, float] = (0.5, 0.3, 0.2)
    encounter_window: tuple[float, float] = (0.2, 0.8)
    miss_distance: float = 500.0
    miss_vertical: float = 50.0
    box_size: tuple[float, float] = (100.0, 400.0)
    box_clearance: float = 50.0
    popup_reveal: tuple[float, float] = (0.1, 0.6)
    formation: str = "none"
    formation_spacing: float = 40.0
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    recording: str = ""
    reference: tuple[float, ...] = ()
    placement: str = "in_place"
    band: tuple[float, float] = (0.0, 1500.0)
    flight_gap: float = 600.0
    bundle: str = ""
    model_file: str = "uncor_1200only_fwse_v1p2.txt"
    hmd_edges_ft: tuple[float, ...] = (0.0, 500.0, 1000.0, 2000.0)
    hmd_proportions: tuple[float, ...] = (5.0, 1.0, 1.0)
    vmd_edges_ft: tuple[float, ...] = (0.0, 100.0, 200.0, 300.0)
    vmd_proportions: tuple[float, ...] = (5.0, 1.0, 1.0)
    initial_separation_ft: tuple[float, float] = (9114.0, 800.0)
    max_attempts: int = 1000
    encounter_set: str = ""
    ownship: str = "uav"
    ownship_model_file: str = "uncor_1200only_rotorcraft_v1p2.txt"

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"scenario.{name}: {why}")

        if self.family not in FAMILIES:
            bad("family", f"must be one of {FAMILIES}, got {self.family!r}")
        if self.dim not in (2, 3):
            bad("dim", f"must be 2 or 3, got {self.dim}")
        if len(self.airspace) != self.dim or any(not a > 0 for a in self.airspace):
            bad("airspace", f"must be {self.dim} positive extents (m), got {tuple(self.airspace)}")
        if self.horizon < 1:
            bad("horizon", f"must be >= 1, got {self.horizon}")
        if not self.dt > 0:
            bad("dt", f"must be > 0, got {self.dt}")
        for name, low in (("n_uavs", 1), ("n_intruders", 0), ("n_boxes", 0), ("n_popups", 0)):
            lo, hi = getattr(self, name)
            if not low <= lo <= hi:
                bad(name, f"must be a range {low} <= lo <= hi, got {(lo, hi)}")
        for name in ("uav_cruise", "uav_altitude", "intruder_speed", "box_size", "encounter_window", "popup_reveal"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                bad(name, f"must be a range 0 <= lo <= hi, got {(lo, hi)}")
        v = self.vehicle
        for name in ("mass", "v_max", "f_max", "goal_tolerance"):
            if not getattr(v, name) > 0:
                bad(f"vehicle.{name}", f"must be > 0, got {getattr(v, name)}")
        for name in ("damping", "v_min"):
            if not getattr(v, name) >= 0:
                bad(f"vehicle.{name}", f"must be >= 0, got {getattr(v, name)}")
        if v.n_faces < 3:
            bad("vehicle.n_faces", f"must be >= 3, got {v.n_faces}")
        if not (v.vz_min <= 0 <= v.vz_max and v.fz_min <= 0 <= v.fz_max):
            bad("vehicle.vz_min", "the vertical speed and force ranges must contain 0")
        if self.uav_cruise[0] <= 0:
            bad("uav_cruise", f"must be > 0, got {self.uav_cruise}")
        if not (v.v_min <= self.uav_cruise[0] and self.uav_cruise[1] <= v.v_max):
            bad("uav_cruise", f"must lie within the vehicle's speed limits [{v.v_min}, {v.v_max}] m/s")
        if self.dim == 3 and not 0 <= self.uav_altitude[0] <= self.uav_altitude[1] <= self.airspace[2]:
            bad("uav_altitude", f"must lie within [0, {self.airspace[2]}] m")
        if self.encounter_window[1] > 1 or self.popup_reveal[1] > 1:
            bad("encounter_window", "fractions of the horizon must be <= 1")
        if len(self.motion_probs) != 3 or any(p < 0 for p in self.motion_probs) or sum(self.motion_probs) <= 0:
            bad("motion_probs", f"must be 3 non-negative weights, got {self.motion_probs}")
        if self.formation not in FORMATIONS:
            bad("formation", f"must be one of {FORMATIONS}, got {self.formation!r}")
        if self.family == "replay" and not self.recording:
            bad("recording", "the replay family needs the path of an ADS-B recording (docs/models.md, \"Recordings\")")
        if self.family == "bundle" and not self.bundle:
            bad("bundle", "the bundle family needs the path of a scenario bundle (.npz, as uavjax falsify writes)")
        if self.reference and len(self.reference) != 3:
            bad("reference", f"must be (lat deg, lon deg, alt m), got {self.reference}")
        if self.placement not in PLACEMENTS:
            bad("placement", f"must be one of {PLACEMENTS}, got {self.placement!r}")
        if len(self.band) != 2 or not self.band[0] < self.band[1]:
            bad("band", f"must be an altitude range (lo, hi) m with lo < hi, got {tuple(self.band)}")
        if not self.flight_gap > 0:
            bad("flight_gap", f"must be > 0 s, got {self.flight_gap}")
        for name in ("hmd", "vmd"):
            edges, weights = getattr(self, f"{name}_edges_ft"), getattr(self, f"{name}_proportions")
            if len(edges) < 2 or edges[0] != 0 or any(b <= a for a, b in zip(edges, edges[1:])):
                bad(f"{name}_edges_ft", f"must be increasing bin edges from 0 (ft), got {tuple(edges)}")
            if len(weights) != len(edges) - 1 or any(not w > 0 for w in weights):
                bad(f"{name}_proportions", f"must be {len(edges) - 1} positive proportions, got {tuple(weights)}")
        if len(self.initial_separation_ft) != 2 or any(x < 0 for x in self.initial_separation_ft):
            bad("initial_separation_ft", f"must be (horizontal, vertical) >= 0 ft, got {self.initial_separation_ft}")
        if self.max_attempts < 1:
            bad("max_attempts", f"must be >= 1, got {self.max_attempts}")
        if self.family in ("uncor", "encounter_set"):
            if self.dim != 3:
                bad("dim", f"the {self.family} family is three-dimensional: must be 3")
            if self.dt != 1.0:
                bad("dt", f"the encounter model steps each second: the {self.family} family needs 1, got {self.dt}")
            if tuple(self.n_intruders) != (1, 1):
                bad("n_intruders", f"an uncorrelated encounter is one intruder: must be [1, 1], got {self.n_intruders}")
        if self.ownship not in OWNSHIPS:
            bad("ownship", f"must be one of {OWNSHIPS}, got {self.ownship!r}")
        if self.family == "uncor" and self.ownship == "model":
            for name, want in (("n_uavs", (1, 1)), ("n_boxes", (0, 0)), ("n_popups", (0, 0))):
                if tuple(getattr(self, name)) != want:
                    bad(name, f"ownship=model: the UAV's route is the model ownship's: must be {list(want)}, got "
                              f"{getattr(self, name)}")
        if self.family == "encounter_set":
            if not self.encounter_set:
                bad("encounter_set", "the encounter_set family needs the folder of an encounter set")
            for name in ("n_uavs",):
                if tuple(getattr(self, name)) != (1, 1):
                    bad(name, f"the UAV flies the set's ownship: must be [1, 1], got {getattr(self, name)}")
            for name in ("n_boxes", "n_popups"):
                if tuple(getattr(self, name)) != (0, 0):
                    bad(name, f"an encounter set has none: must be [0, 0], got {getattr(self, name)}")

    @property
    def max_uavs(self) -> int:
        return self.n_uavs[1]

    @property
    def max_intruders(self) -> int:
        return self.n_intruders[1]

    @property
    def lo(self) -> np.ndarray:
        """(dim,) m lower corner of the airspace."""
        a = np.asarray(self.airspace, float)
        return np.concatenate([-a[:2] / 2, np.zeros(self.dim - 2)])

    @property
    def hi(self) -> np.ndarray:
        a = np.asarray(self.airspace, float)
        return np.concatenate([a[:2] / 2, a[2:]])


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Scenario:
    """One encounter (leading batch axes `...` when batched). d = dim, C/I/B/P = maxima.

    uav_start: (..., C, 2d) initial state [p m, v m/s]; uav_goal: (..., C, d) m;
    uav_cruise: (..., C) m/s; uav_active: (..., C) bool.
    intruder: (..., T+1, I, 2d) TRUE intruder states [p m, v m/s] per step;
    intruder_active: (..., I) bool.
    box_lo, box_hi: (..., B, d) m static no-fly boxes; box_active: (..., B) bool.
    popup_lo, popup_hi: (..., P, d) m; popup_reveal: (..., P) int step from which the
    pop-up exists; popup_active: (..., P) bool.
    index: (...,) int, the scenario's index in its run (with the seed, its identity).
    intruder_reported: (..., T+1, I) bool, the steps a recording has a report of
    (replayed traffic only); report_noise: (..., T+1, I, 2, d) the standard-normal draws
    of the ADS-B position and velocity noise (`adsb.sample_reports`) when they are part
    of the scenario (found by `uavjax falsify`), else None: drawn from the run's stream.
    weight: (...,) the encounter's importance weight (the uncor family; 0: unpaired),
    else None: every scenario counts alike; pairing: how the uncor family paired the
    encounter (`uncor.PairingDraws`: its TCA, HMD, VMD, ...), else None.
    """

    uav_start: jax.Array
    uav_goal: jax.Array
    uav_cruise: jax.Array
    uav_active: jax.Array
    intruder: jax.Array
    intruder_active: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    box_active: jax.Array
    popup_lo: jax.Array
    popup_hi: jax.Array
    popup_reveal: jax.Array
    popup_active: jax.Array
    index: jax.Array
    intruder_reported: jax.Array | None = None
    report_noise: jax.Array | None = None
    weight: jax.Array | None = None
    pairing: PairingDraws | None = None


def formation_offsets(name: str, n: int, spacing: float) -> np.ndarray:
    """Offsets from the leader in the track frame (along, cross), (n, 2) m (thesis 3.3.1)."""
    c = np.arange(n, dtype=float)
    if name == "linear":  # line abreast, thesis 3.3.1.1
        return np.stack([np.zeros(n), c * spacing], -1)
    if name == "triangle":  # a V behind the leader, alternating sides
        rank = np.ceil(c / 2)
        side = np.where(c % 2 == 1, 1.0, -1.0)
        return np.stack([-rank * spacing, side * rank * spacing], -1)
    if name == "trapezoid":  # two rows, the back one wider by half a spacing each side
        row = (c >= 2).astype(float)
        col = np.where(c < 2, c, c - 2) - 0.5 * (c >= 2)
        return np.stack([-row * spacing, col * spacing * (1 + row)], -1)
    return np.zeros((n, 2))


def _count_mask(key, count_range, size):
    n = jax.random.randint(key, (), count_range[0], count_range[1] + 1)
    return jnp.arange(size) < n


def _random_step(key, window, horizon, shape=()):
    """A step drawn uniformly from a window given as fractions of the horizon."""
    lo = int(window[0] * horizon)
    return jax.random.randint(key, shape, lo, max(int(window[1] * horizon), lo + 1))


def _uniform(key, rng, shape=()):
    return jax.random.uniform(key, shape, minval=rng[0], maxval=rng[1])


def _sample_uavs(key, cfg: ScenarioConfig):
    C, dim = cfg.max_uavs, cfg.dim
    keys = jax.random.split(key, 6)
    active = _count_mask(keys[0], cfg.n_uavs, C)
    together = cfg.formation != "none"
    extent = np.abs(formation_offsets(cfg.formation, C, cfg.formation_spacing)).max() if together else 0.0
    n_routes = 1 if together else C
    cruise = _uniform(keys[5], cfg.uav_cruise, (n_routes,))
    z0 = _uniform(keys[3], cfg.uav_altitude, (n_routes, 1))
    z1 = _uniform(keys[4], cfg.uav_altitude, (n_routes, 1))
    # The whole formation stays inside the airspace, and every route (its climb included)
    # is flown at cruise speed within 90 % of the horizon.
    room = 0.45 * min(cfg.airspace[:2]) - extent
    reach = 0.9 * cruise[:, None] * cfg.horizon * cfg.dt
    climb = (z1 - z0) if dim == 3 else jnp.zeros_like(z0)
    span = jnp.minimum(room, 0.5 * jnp.sqrt(jnp.maximum(reach**2 - climb**2, 0.0)))
    theta = jax.random.uniform(keys[1], (n_routes,), maxval=2 * math.pi)
    lateral = jax.random.uniform(keys[2], (n_routes,), minval=-0.3, maxval=0.3)[:, None] * room
    along = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    cross = jnp.stack([-jnp.sin(theta), jnp.cos(theta)], -1)
    start = -span * along + lateral * cross
    goal = span * along + lateral * cross
    if together:
        off = jnp.asarray(formation_offsets(cfg.formation, C, cfg.formation_spacing))
        shift = off[:, :1] * along + off[:, 1:] * cross
        start, goal = start + shift, goal + shift
    if dim == 3:
        start = jnp.concatenate([start, jnp.broadcast_to(z0, (start.shape[0], 1))], -1)
        goal = jnp.concatenate([goal, jnp.broadcast_to(z1, (goal.shape[0], 1))], -1)
    start = jnp.broadcast_to(start, (C, dim))
    goal = jnp.broadcast_to(goal, (C, dim))
    cruise = jnp.broadcast_to(cruise, (C,))
    direction = (goal - start) / jnp.linalg.norm(goal - start, axis=-1, keepdims=True)
    state = jnp.concatenate([start, cruise[:, None] * direction], -1)
    return state, goal, cruise, active


def _sample_boxes(key, cfg: ScenarioConfig, count_range, points, points_active):
    """Boxes spanning the full height; any covering an active start or goal is dropped."""
    size = count_range[1]
    k_n, k_c, k_s = jax.random.split(key, 3)
    active = _count_mask(k_n, count_range, size)
    inner = 0.35 * jnp.asarray(cfg.airspace[:2])
    centre = jax.random.uniform(k_c, (size, 2), minval=-inner, maxval=inner)
    half = _uniform(k_s, cfg.box_size, (size, 2)) / 2
    lo, hi = centre - half, centre + half
    if cfg.dim == 3:
        lo = jnp.concatenate([lo, jnp.zeros((size, 1))], -1)
        hi = jnp.concatenate([hi, jnp.full((size, 1), cfg.airspace[2])], -1)
    m = cfg.box_clearance
    covers = jnp.all((points[None, :, :2] > lo[:, None, :2] - m) & (points[None, :, :2] < hi[:, None, :2] + m), -1)
    active = active & ~jnp.any(covers & points_active[None], -1)
    return lo, hi, active


def intruder_track(cfg: ScenarioConfig, anchor_time, anchor_state, speed, heading, turn_rate, accel, climb):
    """TRUE states of ONE intruder, (T+1, 2d), passing `anchor_state` at `anchor_time` s.

    Speed s(τ) = clip(s + a τ) within `intruder_speed`, heading ψ(τ) = ψ + ω τ (from
    north, clockwise), constant climb rate; positions integrate the velocity with the
    trapezoid rule on the step grid (exact for straight and accelerating tracks), and
    the anchor between two steps is their linear interpolation (so the track is a
    continuous function of every argument: `uavjax.studies.falsify` differentiates it).
    """
    dt, T = cfg.dt, cfg.horizon
    tau = jnp.arange(T + 1) * dt - anchor_time
    s = jnp.clip(speed + accel * tau, *cfg.intruder_speed)
    psi = heading + turn_rate * tau
    vel = jnp.stack([s * jnp.sin(psi), s * jnp.cos(psi)], -1)
    if cfg.dim == 3:
        vel = jnp.concatenate([vel, jnp.broadcast_to(climb, (T + 1, 1))], -1)
    steps = 0.5 * dt * (vel[1:] + vel[:-1])
    pos = jnp.concatenate([jnp.zeros((1, cfg.dim)), jnp.cumsum(steps, 0)])
    at = anchor_time / dt
    lo = jnp.clip(jnp.floor(at), 0, max(T - 1, 0)).astype(jnp.int32)
    frac = at - lo
    anchor = (1 - frac) * pos[lo] + frac * pos[jnp.minimum(lo + 1, T)]
    pos = pos - anchor + anchor_state
    return jnp.concatenate([pos, vel], -1)


def aim_point(cfg: ScenarioConfig, uav_state, uav_goal, target, time):
    """Where UAV `target` is at `time` s on its nominal route (straight at cruise, then
    held at the goal): (position (d,) m, velocity (d,) m/s, zero once it reached its goal)."""
    dim = cfg.dim
    start, goal = uav_state[target, :dim], uav_goal[target]
    leg = goal - start
    length = jnp.linalg.norm(leg)
    flown = jnp.linalg.norm(uav_state[target, dim:]) * time
    nominal = start + leg / length * jnp.minimum(flown, length)
    return nominal, jnp.where(flown < length, uav_state[target, dim:], 0.0)


def _anchor(k_target, k_step, cfg: ScenarioConfig, uav_state, uav_goal, uav_active):
    """Where an intruder meets the UAVs: a random active UAV and a step within the
    encounter window; returns (the UAV, step, its nominal position then (d,) m, its
    nominal velocity then (d,) m/s: zero once it reached its goal)."""
    target = jax.random.categorical(k_target, jnp.where(uav_active, 0.0, -jnp.inf))
    step = _random_step(k_step, cfg.encounter_window, cfg.horizon)
    return (target, step, *aim_point(cfg, uav_state, uav_goal, target, step * cfg.dt))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class IntruderDraws:
    """The draws of ONE scenario's intruders that `intruder_tracks` turns into their TRUE
    paths (the encounter family's random parameters; leading axes `...` when batched).

    target: (..., I) int the UAV each is aimed at; motion: (..., I) int 0 straight,
    1 turning, 2 accelerating; anchor_time: (..., I) s when it passes its aim point;
    miss: (..., I, d) m the aim point's offset from the target's nominal position then;
    speed: (..., I) m/s at the aim point; heading: (..., I) rad from north, clockwise;
    turn_rate: (..., I) rad/s; accel: (..., I) m/s² along track; climb: (..., I) m/s.
    """

    target: jax.Array
    motion: jax.Array
    anchor_time: jax.Array
    miss: jax.Array
    speed: jax.Array
    heading: jax.Array
    turn_rate: jax.Array
    accel: jax.Array
    climb: jax.Array


def intruder_tracks(cfg: ScenarioConfig, draws: IntruderDraws, uav_state, uav_goal) -> jax.Array:
    """The TRUE paths (T+1, I, 2d) of ONE scenario's intruders from their draws."""

    def one(target, time, miss, speed, heading, omega, accel, climb):
        nominal, _ = aim_point(cfg, uav_state, uav_goal, target, time)
        return intruder_track(cfg, time, nominal + miss, speed, heading, omega, accel, climb)

    d = draws
    tracks = jax.vmap(one)(d.target, d.anchor_time, d.miss, d.speed, d.heading, d.turn_rate, d.accel, d.climb)
    return jnp.swapaxes(tracks, 0, 1)


def _draw_intruders(key, cfg: ScenarioConfig, uav_active):
    """The intruders' count mask (I,) and their draws (thesis 3.2; docs/models.md, "Scenarios")."""
    I, dim = cfg.max_intruders, cfg.dim
    k_n, k_each = jax.random.split(key)
    active = _count_mask(k_n, cfg.n_intruders, I)

    def one(k):
        ks = jax.random.split(k, 9)
        target = jax.random.categorical(ks[0], jnp.where(uav_active, 0.0, -jnp.inf))
        step = _random_step(ks[1], cfg.encounter_window, cfg.horizon)
        miss = jax.random.normal(ks[2], (dim,)) * jnp.array([cfg.miss_distance] * 2 + [cfg.miss_vertical] * (dim - 2))
        motion = jax.random.categorical(ks[3], jnp.log(jnp.asarray(cfg.motion_probs)))
        omega = jnp.where(motion == 1, _uniform(ks[4], (-1, 1)) * math.radians(cfg.intruder_turn_rate_deg), 0.0)
        accel = jnp.where(motion == 2, _uniform(ks[5], (-1, 1)) * cfg.intruder_accel, 0.0)
        climb = _uniform(ks[6], (-1, 1)) * cfg.intruder_vertical_speed if dim == 3 else jnp.zeros(())
        speed = _uniform(ks[7], cfg.intruder_speed)
        heading = jax.random.uniform(ks[8], maxval=2 * math.pi)
        return IntruderDraws(target, motion, step * cfg.dt, miss, speed, heading, omega, accel, climb)

    return active, jax.vmap(one)(jax.random.split(k_each, I))


def _window_start(traffic, row):
    """The first step of window `row`, the row-th of the window starts that have a member."""
    count = jnp.asarray(traffic.window_count)
    run = jnp.searchsorted(count, row, side="right") - 1
    return jnp.asarray(traffic.window_lo)[run] + row - count[run]


def _members(traffic, start):
    """(F,) bool: the flights a scenario of the window from step `start` may take."""
    inside = (jnp.asarray(traffic.member_lo) <= start) & (start < jnp.asarray(traffic.member_hi))
    flags = jnp.zeros(traffic.n_flights, jnp.int32).at[jnp.asarray(traffic.member_flight)].max(inside.astype(jnp.int32))
    return flags > 0


def _recorded_window(traffic, cfg: ScenarioConfig, start, flights):
    """The window from step `start` of the given flights (k,), time-major: states
    (T+1, k, 2d) [p m, v m/s] and reported (T+1, k). The flights stay in host memory (an
    archive's are GBs): only the window comes to the device."""
    n, dim, k = cfg.horizon + 1, cfg.dim, flights.shape[0]
    shapes = (jax.ShapeDtypeStruct((n, k, 6), np.float32), jax.ShapeDtypeStruct((n, k), np.bool_))
    states, reported = jax.pure_callback(lambda f, s: traffic.window(np.asarray(f), np.asarray(s), n), shapes,
                                         flights, start, vmap_method="expand_dims")
    states = states.astype(jax.dtypes.canonicalize_dtype(float))  # kept as float32, computed as the rest
    return jnp.concatenate([states[..., :dim], states[..., 3 : 3 + dim]], -1), reported


def _replay_in_place(key, cfg: ScenarioConfig):
    """Intruders as recorded: a random window, the flights passing through the airspace
    within the altitude band during it (`replay`), at most `max_intruders` of them."""
    traffic = replay_traffic(cfg)
    n_tracks, I = traffic.n_flights, cfg.max_intruders
    k_w, k_pick = jax.random.split(key)
    start = _window_start(traffic, jax.random.randint(k_w, (), 0, traffic.n_windows))
    member = _members(traffic, start)
    pick = jax.lax.top_k(member + 0.5 * jax.random.uniform(k_pick, (n_tracks,)), min(I, n_tracks))[1]
    states, reported = _recorded_window(traffic, cfg, start, pick)
    active = member[pick]
    if I > n_tracks:  # fewer usable flights than slots: pad with inactive copies
        pad = I - n_tracks
        states = jnp.concatenate([states, jnp.repeat(states[:, :1], pad, 1)], 1)
        reported = jnp.concatenate([reported, jnp.repeat(reported[:, :1], pad, 1)], 1)
        active = jnp.concatenate([active, jnp.zeros(pad, bool)])
    return states, active, reported


def _replay_transplant(key, cfg: ScenarioConfig, uav_state, uav_goal, uav_active):
    """Recorded tracks moved onto the UAV routes: each intruder is a random usable window
    of a random track, turned about the vertical by a random angle and translated so that
    at a step of the encounter window it passes a UAV's nominal position at a miss
    distance ACROSS the relative track, N(0, miss_distance) horizontally and
    N(0, miss_vertical) vertically: for straight motion that step is the closest approach."""
    traffic = replay_traffic(cfg)
    I, dim = cfg.max_intruders, cfg.dim
    k_n, k_each = jax.random.split(key)
    active = _count_mask(k_n, cfg.n_intruders, I)

    def one(k):
        ks = jax.random.split(k, 7)
        _, step, nominal, v_uav = _anchor(ks[0], ks[1], cfg, uav_state, uav_goal, uav_active)
        start = _window_start(traffic, jax.random.randint(ks[2], (), 0, traffic.n_windows))
        track_ = jax.random.categorical(ks[3], jnp.where(_members(traffic, start), 0.0, -jnp.inf))
        states, reported = _recorded_window(traffic, cfg, start, track_[None])
        states, reported = states[:, 0], reported[:, 0]
        psi = jax.random.uniform(ks[4], maxval=2 * math.pi)
        turn = jnp.array([[jnp.cos(psi), -jnp.sin(psi)], [jnp.sin(psi), jnp.cos(psi)]])
        p_h, v_h = states[:, :2] @ turn.T, states[:, dim : dim + 2] @ turn.T
        rel = v_h[step] - v_uav[:2]
        across = jnp.array([-rel[1], rel[0]]) / jnp.maximum(jnp.linalg.norm(rel), 1e-9)
        p_h = p_h - p_h[step] + nominal[:2] + jax.random.normal(ks[5]) * cfg.miss_distance * across
        parts = [p_h]
        if dim == 3:
            miss_v = jax.random.normal(ks[6]) * cfg.miss_vertical
            parts.append(states[:, 2:3] - states[step, 2] + nominal[2] + miss_v)
        return jnp.concatenate(parts + [v_h, states[:, dim + 2 :]], -1), reported

    tracks, reported = jax.vmap(one)(jax.random.split(k_each, I))  # (I, T+1, 2d), (I, T+1)
    return jnp.swapaxes(tracks, 0, 1), active, jnp.swapaxes(reported, 0, 1)


def sample_one(key, cfg: ScenarioConfig, index) -> Scenario:
    """Scenario `index` of the run with root `key` (thesis 3.11-3.36; docs/models.md,
    "Scenarios"); for the bundle family, encounter `index` of the bundle file."""
    if cfg.family == "bundle":
        return bundled(key, cfg, index)
    return sample_encounter(key, cfg, index)[0]


def sample_encounter(key, cfg: ScenarioConfig, index) -> tuple[Scenario, IntruderDraws | None]:
    """Scenario `index` of the run with root `key` and, for the encounter family, its
    intruders' draws (None for the other families)."""
    scenario, k_int = _context(key, cfg, index)
    if cfg.family == "encounter_set":
        return _from_set(cfg, scenario, index), None
    if cfg.family == "uncor":
        one = lambda a: a[None]
        return jax.tree_util.tree_map(lambda a: a[0], _paired(cfg, jax.tree_util.tree_map(one, scenario),
                                                               k_int[None])), None
    reported, draws = None, None
    state, goal, uav_active = scenario.uav_start, scenario.uav_goal, scenario.uav_active
    if cfg.family == "replay" and cfg.placement == "in_place":
        intruder, intruder_active, reported = _replay_in_place(k_int, cfg)
    elif cfg.family == "replay":
        intruder, intruder_active, reported = _replay_transplant(k_int, cfg, state, goal, uav_active)
    else:
        intruder_active, draws = _draw_intruders(k_int, cfg, uav_active)
        intruder = intruder_tracks(cfg, draws, state, goal)
    scenario = dataclasses.replace(scenario, intruder=intruder, intruder_active=intruder_active,
                                   intruder_reported=reported)
    return scenario, draws


def _context(key, cfg: ScenarioConfig, index) -> tuple[Scenario, jax.Array]:
    """Scenario `index` without its intruders (None), and the key they are drawn from."""
    k = jax.random.fold_in(key, index)
    k_uav, k_box, k_pop, k_int, k_rev = jax.random.split(k, 5)
    state, goal, cruise, uav_active = _sample_uavs(k_uav, cfg)
    points = jnp.concatenate([state[:, : cfg.dim], goal])
    points_active = jnp.concatenate([uav_active, uav_active])
    box_lo, box_hi, box_active = _sample_boxes(k_box, cfg, cfg.n_boxes, points, points_active)
    pop_lo, pop_hi, pop_active = _sample_boxes(k_pop, cfg, cfg.n_popups, points, points_active)
    reveal = _random_step(k_rev, cfg.popup_reveal, cfg.horizon, (cfg.n_popups[1],))
    scenario = Scenario(
        uav_start=state,
        uav_goal=goal,
        uav_cruise=cruise,
        uav_active=uav_active,
        intruder=None,
        intruder_active=None,
        box_lo=box_lo,
        box_hi=box_hi,
        box_active=box_active,
        popup_lo=pop_lo,
        popup_hi=pop_hi,
        popup_reveal=reveal,
        popup_active=pop_active,
        index=jnp.asarray(index, jnp.int32),
    )
    return scenario, k_int


def _from_set(cfg: ScenarioConfig, scenario: Scenario, index) -> Scenario:
    """Encounter `index` (modulo their number) of the set: the UAV on the ownship's route,
    the intruder on its track, both moved by the route's centring shift; its weight."""
    data = read_encounter_set(cfg.encounter_set, cfg.horizon)
    start, goal, cruise, shift = (jnp.asarray(a) for a in routes(data))
    row = jnp.asarray(index) % len(data.ids)
    direction = (goal[row] - start[row]) / jnp.maximum(jnp.linalg.norm(goal[row] - start[row]), 1e-9)
    intruder = jnp.asarray(data.intruder)[row]
    intruder = intruder.at[:, :2].add(shift[row])
    return dataclasses.replace(
        scenario, uav_start=jnp.concatenate([start[row], cruise[row] * direction])[None], uav_goal=goal[row][None],
        uav_cruise=cruise[row][None], uav_active=jnp.ones(1, bool), intruder=intruder[:, None, :],
        intruder_active=jnp.ones(1, bool), weight=jnp.asarray(data.weight)[row])


def _paired(cfg: ScenarioConfig, scenarios: Scenario, keys) -> Scenario:
    """A batch of uncor scenarios (B,) with their intruders paired and weighted (`uncor.pair`)."""
    aim = lambda *a: aim_point(cfg, *a)
    if cfg.ownship == "model":  # the UAV's route: a model ownship's (its own key: the pairing's stays)
        start, goal, cruise, found = model_ownships(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys), cfg)
        direction = (goal - start) / jnp.maximum(jnp.linalg.norm(goal - start, axis=-1, keepdims=True), 1e-9)
        scenarios = dataclasses.replace(
            scenarios, uav_start=jnp.concatenate([start, cruise[:, None] * direction], -1)[:, None],
            uav_goal=goal[:, None], uav_cruise=cruise[:, None], uav_active=found[:, None])
    draw_step = lambda k: _random_step(k, cfg.encounter_window, cfg.horizon)
    intruder, active, draws = pair(keys, cfg, scenarios.uav_start, scenarios.uav_goal, scenarios.uav_active, aim,
                                   draw_step)
    if cfg.ownship == "model":  # no ownship found in max_attempts: no encounter, weight 0
        active = active & scenarios.uav_active
        draws = dataclasses.replace(draws, weight=jnp.where(scenarios.uav_active[:, 0], draws.weight, 0.0),
                                    paired=draws.paired & scenarios.uav_active[:, 0])
    return dataclasses.replace(scenarios, intruder=intruder, intruder_active=active, weight=draws.weight,
                               pairing=draws)


# ---------------------------------------------------------------- the bundle family


def with_draws(cfg: ScenarioConfig, scenario: Scenario, draws: IntruderDraws, noise=None) -> Scenario:
    """ONE `scenario` with the intruders of `draws` and, when given, its own ADS-B noise
    draws (T+1, I, 2, d)."""
    tracks = intruder_tracks(cfg, draws, scenario.uav_start, scenario.uav_goal)
    return dataclasses.replace(scenario, intruder=tracks, report_noise=noise)


@lru_cache(maxsize=8)
def read_bundle(cfg: ScenarioConfig) -> dict[str, np.ndarray]:
    """The encounters of `scenario.bundle` (an .npz as `uavjax falsify` writes it: `seed`
    (), `index` (K,) the context scenarios, `draw_*` (K, I, ...) the `IntruderDraws` fields
    and optionally `report_noise` (K, T+1, I, 2, d)), checked against the config's shapes."""
    path = cfg.bundle
    bad = lambda why: ValueError(f"scenario.bundle: {path}: {why}")
    try:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise bad(f"not a readable .npz bundle ({e})") from None
    fields = [f"draw_{f.name}" for f in dataclasses.fields(IntruderDraws)]
    missing = [k for k in ["seed", "index"] + fields if k not in data]
    if missing:
        raise bad(f"lacks {', '.join(missing)}")
    n, I, d = len(data["index"]), cfg.max_intruders, cfg.dim
    if n == 0:
        raise bad("holds no encounter")
    if data["draw_miss"].shape != (n, I, d):
        raise bad(f"its encounters have {data['draw_miss'].shape[1:]} intruders x dims, the scenario settings "
                  f"({I}, {d}): replay it with the settings of the run that wrote it")
    if "report_noise" in data and data["report_noise"].shape != (n, cfg.horizon + 1, I, 2, d):
        raise bad(f"its ADS-B noise has shape {data['report_noise'].shape[1:]}, the scenario settings need "
                  f"{(cfg.horizon + 1, I, 2, d)}")
    return data


def bundled(key, cfg: ScenarioConfig, index) -> Scenario:
    """Encounter `index` (modulo their number) of the bundle file: the family's scenario of
    its context index (drawn with root `key`: the bundle's seed) with the bundle's intruder
    draws and ADS-B noise. It keeps the context's index, so the ADS-B and planner streams
    are the ones of the run that wrote it, and it replays exactly."""
    data = read_bundle(cfg)
    row = jnp.asarray(index) % len(data["index"])
    scenario, _ = sample_encounter(key, cfg, jnp.asarray(data["index"])[row])
    draws = IntruderDraws(**{f.name: jnp.asarray(data[f"draw_{f.name}"])[row] for f in dataclasses.fields(IntruderDraws)})
    noise = jnp.asarray(data["report_noise"])[row] if "report_noise" in data else None
    return with_draws(cfg, scenario, draws, noise)


@partial(jax.jit, static_argnames=("cfg", "n"))
def sample(key, cfg: ScenarioConfig, n: int, start=0) -> Scenario:
    """Scenarios start .. start+n-1 of the run with root `key`, batched on a leading axis."""
    return sample_at(key, cfg, start + jnp.arange(n))


def sample_at(key, cfg: ScenarioConfig, indices) -> Scenario:
    """Scenarios `indices` (n,) of the run with root `key`, batched on a leading axis (the
    uncor family pairs the whole batch at once: the same scenarios, sooner)."""
    if cfg.family == "uncor":
        return _paired(cfg, *jax.vmap(lambda i: _context(key, cfg, i))(indices))
    return jax.vmap(lambda i: sample_one(key, cfg, i))(indices)
