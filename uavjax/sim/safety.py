"""Safety metrics: fly a plan against the TRUE intruder tracks and score it.

Separation standards (docs/models.md, "Metrics"): NMAC is 500 ft horizontally and 100 ft vertically
at the same time; loss of DAA well clear follows DO-365 Phase I (DAIDALUS' WCV_TAUMOD
with DMOD = HMD* = 4,000 ft, h* = 450 ft, modified tau* = 35 s, TCOA = 0). Counts are
EVENTS: the steps at which a (UAV, intruder) pair enters the condition. In 2-D every
aircraft is taken to fly at the same altitude (vertical separation 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .adsb import Reports
from .dynamics import Trajectory, safe_norm, signed_box_distance
from .scenario import Scenario, ScenarioConfig
from .tracking import AxisModel, Track, lookahead_position

FT = 0.3048


@dataclass(frozen=True)
class SafetyConfig:
    """Separation minima (m, s) and the tracking look-aheads (s) for the metrics, and the
    planning margins a `verify.Problem` gets: intruder_box, the half-size of an intruder's
    box before its 2σ inflation (thesis 3.34; default the NMAC distance, 500 ft: with the
    thesis's 75 m threat radius a plan that skims the box passes 137 m from the intruder, an
    NMAC; `safety.intruder_box=75` is the thesis's figure) and intruder_box_vertical, its
    vertical half-size in 3-D (default the NMAC's 100 ft: outside the box of half-sizes
    (500, 500, 100) ft is outside the NMAC cylinder, and a cube would make the planner climb
    five times as far as an NMAC needs); uav_separation, between UAVs (thesis safety margin
    10 m); corner_angle_deg, γ of the corner-cutting margin."""

    nmac_horizontal: float = 500 * FT
    nmac_vertical: float = 100 * FT
    well_clear_horizontal: float = 4000 * FT
    well_clear_vertical: float = 450 * FT
    well_clear_tau: float = 35.0
    lookahead: tuple[float, float] = (10.0, 30.0)
    intruder_box: float = 500 * FT
    intruder_box_vertical: float = 100 * FT
    uav_separation: float = 10.0
    corner_angle_deg: float = 45.0

    def __post_init__(self):
        for name in ("nmac_horizontal", "nmac_vertical", "well_clear_horizontal", "well_clear_vertical",
                     "intruder_box", "intruder_box_vertical", "uav_separation"):
            if not getattr(self, name) > 0:
                raise ValueError(f"safety.{name}: must be > 0, got {getattr(self, name)}")
        if not self.well_clear_tau >= 0:
            raise ValueError(f"safety.well_clear_tau: must be >= 0 s (0: a cylinder), got {self.well_clear_tau}")
        if len(self.lookahead) != 2 or any(not x > 0 for x in self.lookahead):
            raise ValueError(f"safety.lookahead: must be two positive times (s), got {self.lookahead}")

    def intruder_half(self, dim: int) -> tuple[float, ...]:
        """(d,) m: the half-sizes of an intruder's box before its 2σ inflation."""
        return (self.intruder_box,) * 2 + (self.intruder_box_vertical,) * (dim - 2)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Metrics:
    """Per-scenario results (leading batch axes `...`); +inf where a pair does not exist.

    min_horizontal / min_vertical: (..., C, I) m, closest horizontal / vertical distance
    from each UAV to each intruder over the flight (each at its own step);
    closest_horizontal / closest_vertical: (..., C, I) m, the pair's horizontal and
    vertical distance at the SAME step, the one where it comes nearest the NMAC cylinder
    in the cylinder's units, max(h / nmac_horizontal, v / nmac_vertical) (< 1 at an NMAC); well_clear_lost:
    (..., C, I) bool, the pair lost well clear at some step; min_horizontal_uav / min_vertical_uav:
    (..., C, C) m between UAVs; box_distance: (..., C, B) m smallest signed distance to
    each static box (< 0: inside); popup_distance: (..., C, P) m, the same after reveal;
    popup_warning: (..., C, P) m, each UAV's signed distance to each pop-up at its reveal
    less the UAV's braking distance then, (v² − v_min²) / 2a at full horizontal force a =
    f_max / m (< 0: revealed too late, no braking that starts at the reveal stops short of
    it; +inf where popup_distance is);
    nmac: (...,) events; well_clear_loss: (...,) events; reached_goal_step: (..., C) the
    first step within the goal tolerance as a Euclidean radius, -1 if never (a metric of
    the flight: not the MILP's arrival step, which holds a per-axis window until T);
    path_length: (..., C) m;
    fuel: (..., C) N s (Σ|f|₁ dt); track_rmse: (..., 2) m, RMSE of the position the
    tracker predicts at the two look-aheads (NaN when no established track has a
    look-ahead in the horizon); extrapolation_rmse: (..., 2) m, the same for the last
    report extrapolated with its own velocity (the baseline a filter must beat);
    rejected_reports: (..., I) reports of each intruder the tracker's innovation gate
    rejected (0 where none exists); turn_probability: (..., I) an IMM tracker's total
    probability of its turn modes averaged over the track's established steps (a turning
    intruder shows as one near 1; 0 for a tracker without turn modes, and where no
    intruder or no established track exists).
    """

    min_horizontal: jax.Array
    min_vertical: jax.Array
    closest_horizontal: jax.Array
    closest_vertical: jax.Array
    well_clear_lost: jax.Array
    min_horizontal_uav: jax.Array
    min_vertical_uav: jax.Array
    box_distance: jax.Array
    popup_distance: jax.Array
    popup_warning: jax.Array
    nmac: jax.Array
    well_clear_loss: jax.Array
    reached_goal_step: jax.Array
    path_length: jax.Array
    fuel: jax.Array
    track_rmse: jax.Array
    extrapolation_rmse: jax.Array
    rejected_reports: jax.Array
    turn_probability: jax.Array


def _turn_probability(model, track: Track, reports: Reports, scenario: Scenario, established_after: int):
    """(I,) the turn modes' probability averaged over each established track's steps."""
    if track.mode_probability is None:
        return jnp.zeros(scenario.intruder_active.shape)
    turning = jnp.asarray([w != 0 for w in model.turn_rates])
    p_turn = jnp.sum(jnp.where(turning, track.mode_probability, 0.0), -1)  # (T+1, I)
    established = _established(track, reports, established_after) & scenario.intruder_active
    count = jnp.sum(established, 0)
    return jnp.where(count > 0, jnp.sum(jnp.where(established, p_turn, 0.0), 0) / jnp.maximum(count, 1), 0.0)


def _established(track: Track, reports: Reports, established_after: int):
    """(T+1, I) bool: the track has fused `established_after` reports by then."""
    fused = reports.received if track.rejected is None else reports.received & ~track.rejected
    return jnp.cumsum(fused.astype(jnp.int32), axis=0) >= established_after


def well_clear_violation(rel_pos, rel_vel, vertical, cfg: SafetyConfig):
    """DO-365 Phase I loss of well clear (DAIDALUS WCV_TAUMOD, TCOA = 0).

    rel_pos, rel_vel: (..., 2) horizontal relative position (m) and velocity (m/s);
    vertical: (...,) |Δz| m. Horizontal WCV: r <= DMOD, or converging (s·v < 0) with
    modified tau (DMOD² - r²) / (s·v) <= tau* and horizontal miss distance at CPA,
    hmd² = r² - (s·v)²/|v|², <= HMD*². Both tests are multiplied out (s·v < 0, |v|² > 0)
    so that no division or square root is needed. With tau* = 0 the volume is the
    cylinder r <= DMOD, |Δz| <= the vertical (the small-UAS well clear, `safety=small_uas`).
    """
    d2 = cfg.well_clear_horizontal**2
    r2 = jnp.sum(rel_pos**2, -1)
    sv = jnp.sum(rel_pos * rel_vel, -1)
    vv = jnp.sum(rel_vel**2, -1)
    soon = r2 - d2 <= -cfg.well_clear_tau * sv
    near_miss = r2 * vv - sv**2 <= d2 * vv
    horizontal = (r2 <= d2) | ((sv < 0) & soon & near_miss)
    return horizontal & (vertical <= cfg.well_clear_vertical)


def _encounters(cfg: ScenarioConfig, safety: SafetyConfig, scenario: Scenario, p_u, v_u):
    """The closest approaches over the flight, squared horizontal and vertical (C, I) to
    intruders and (C, C) between UAVs, signed distances (C, B) to boxes and (C, P) to
    revealed pop-ups; each pair's squared horizontal and vertical distance (C, I) at its
    step nearest the NMAC cylinder, and whether it ever lost well clear (C, I); the NMAC
    and well-clear-loss event counts. p_u, v_u: (T+1, C, d)."""
    dim, inf = cfg.dim, jnp.inf
    p_i, v_i = scenario.intruder[..., :dim], scenario.intruder[..., dim:]  # (T+1, I, d)
    pair = scenario.uav_active[:, None] & scenario.intruder_active[None, :]  # (C, I)

    def separations(pu, vu, pi, vi, t):
        """At one step: the distances above, the squared cylinder distance and the NMAC and WCV flags (C, I)."""
        rel, rel_v = pu[:, None] - pi[None], vu[:, None] - vi[None]
        horiz2 = jnp.sum(rel[..., :2] ** 2, -1)  # squared: the root is taken once, of the minimum
        vert = jnp.abs(rel[..., 2]) if dim == 3 else jnp.zeros_like(horiz2)
        cyl2 = jnp.maximum(horiz2 / safety.nmac_horizontal**2, vert**2 / safety.nmac_vertical**2)
        nmac = (horiz2 < safety.nmac_horizontal**2) & (vert < safety.nmac_vertical) & pair
        wcv = well_clear_violation(rel[..., :2], rel_v[..., :2], vert, safety) & pair
        rel_uu = pu[:, None] - pu[None]
        h2_uu = jnp.sum(rel_uu[..., :2] ** 2, -1)
        v_uu = jnp.abs(rel_uu[..., 2]) if dim == 3 else jnp.zeros_like(h2_uu)
        box = signed_box_distance(pu[:, None], scenario.box_lo, scenario.box_hi)
        pop = signed_box_distance(pu[:, None], scenario.popup_lo, scenario.popup_hi)
        pop = jnp.where(t >= scenario.popup_reveal[None], pop, inf)
        return (horiz2, vert, h2_uu, v_uu, box, pop), (cyl2, horiz2, vert), nmac, wcv

    # One scan over time keeps the (C, I) pair quantities of a step in registers instead
    # of materialising (T+1, C, I) arrays once per statistic.
    def step(carry, inputs):
        lowest, closest, nmac_before, wcv_before, lost, n_nmac, n_wcv = carry
        now, at, nmac, wcv = separations(*inputs)
        lowest = jax.tree_util.tree_map(jnp.minimum, lowest, now)
        nearer = at[0] < closest[0]
        closest = jax.tree_util.tree_map(lambda new, old: jnp.where(nearer, new, old), at, closest)
        n_nmac = n_nmac + jnp.sum(nmac & ~nmac_before)  # events: entries into the condition
        n_wcv = n_wcv + jnp.sum(wcv & ~wcv_before)
        return (lowest, closest, nmac, wcv, lost | wcv, n_nmac, n_wcv), None

    steps = jnp.arange(p_u.shape[0])
    shapes, at, flag, _ = jax.eval_shape(separations, p_u[0], v_u[0], p_i[0], v_i[0], 0)
    full = lambda s: jnp.full(s.shape, inf, s.dtype)
    no = jnp.zeros(flag.shape, bool)
    start = (jax.tree_util.tree_map(full, shapes), jax.tree_util.tree_map(full, at), no, no, no, 0, 0)
    (lowest, (_, h2_at, v_at), _, _, lost, n_nmac, n_wcv), _ = jax.lax.scan(step, start, (p_u, v_u, p_i, v_i, steps))
    return lowest, (h2_at, v_at, lost), n_nmac, n_wcv


def predictions(model: AxisModel, track: Track, scenario: Scenario, reports: Reports, truth_at,
                dim: int, dt: float, lookahead: float, established_after: int, turn_steps: int):
    """The positions predicted `lookahead` s ahead from every step, and where they count:
    (scored (T+1-n, I) bool, the tracker's (T+1-n, I, d) m, the last report extrapolated
    with its own velocity to the same instant (same shape), the truth then (same shape)),
    n = lookahead / dt steps; scored: an established track of an active intruder, to a step
    `truth_at` (T+1, I) marks. None when the look-ahead passes the horizon."""
    steps = int(round(lookahead / dt))
    n = scenario.intruder.shape[0]
    if steps >= n:
        return None
    established = _established(track, reports, established_after)
    ok = (established & scenario.intruder_active[None])[: n - steps] & truth_at[steps:]
    truth = scenario.intruder[steps:, :, :dim]
    kalman = lookahead_position(model, track, steps, turn_steps)[: n - steps]
    step = jnp.arange(n)[:, None]
    last = jax.lax.cummax(jnp.where(reports.received, step, 0), axis=0)  # the latest report's step
    take = lambda a: jnp.take_along_axis(a, last[..., None], axis=0)
    extrapolated = (take(reports.pos) + ((step + steps - last) * dt)[..., None] * take(reports.vel))[: n - steps]
    return ok, kalman, extrapolated, truth


def _tracking_errors(*args):
    """() m each: the RMSE of the tracker's and of the extrapolated last report's
    `predictions`; NaN when none counts."""
    out = predictions(*args)
    if out is None:
        return jnp.nan, jnp.nan
    ok, kalman, extrapolated, truth = out

    def rmse(predicted):
        err2 = jnp.where(ok, jnp.sum((predicted - truth) ** 2, -1), 0.0)
        count = jnp.sum(ok)
        return jnp.where(count > 0, jnp.sqrt(jnp.sum(err2) / jnp.maximum(count, 1)), jnp.nan)

    return rmse(kalman), rmse(extrapolated)


def evaluate(
    cfg: ScenarioConfig,
    safety: SafetyConfig,
    scenario: Scenario,
    flight: Trajectory,
    track: Track,
    model: AxisModel,
    reports: Reports,
    established_after: int = 3,
    truth_at: jax.Array | None = None,
    turn_steps: int = 0,
) -> Metrics:
    """Metrics of ONE scenario. `track` (T+1, I, ...) is the tracker's output for it from
    `reports` (all that came; the tracker fused those its gate did not reject); a track
    counts for the tracking error once `established_after` reports were fused, scored against the
    truth at the steps `truth_at` (T+1, I) marks (default: every step; for the
    recording's own reports, the steps where a report came), predicted along the turn of
    the last `turn_steps` steps where that is > 0 (`tracking.lookahead_position`)."""
    dim, dt, inf = cfg.dim, cfg.dt, jnp.inf
    p_u = jnp.swapaxes(flight.states[..., :dim], 0, 1)  # (T+1, C, d): the flight turned time-major
    v_u = jnp.swapaxes(flight.states[..., dim:], 0, 1)
    pair = scenario.uav_active[:, None] & scenario.intruder_active[None, :]  # (C, I)
    C = p_u.shape[1]
    uu = scenario.uav_active[:, None] & scenario.uav_active[None, :] & ~jnp.eye(C, dtype=bool)

    (horiz2, vert, h2_uu, v_uu, box, pop), (h2_at, v_at, lost), n_nmac, n_wcv = _encounters(
        cfg, safety, scenario, p_u, v_u)
    horiz, h_uu = jnp.sqrt(horiz2), jnp.sqrt(h2_uu)
    box = jnp.where(scenario.uav_active[:, None] & scenario.box_active[None], box, inf)
    pop = jnp.where(scenario.uav_active[:, None] & scenario.popup_active[None], pop, inf)

    lim, horizon = cfg.vehicle, p_u.shape[0] - 1
    reveal = jnp.clip(scenario.popup_reveal, 0, horizon)  # (P,)
    at_reveal = signed_box_distance(p_u[reveal].swapaxes(0, 1), scenario.popup_lo, scenario.popup_hi)  # (C, P)
    speed2 = jnp.sum(v_u[reveal, :, :2] ** 2, -1).T  # (C, P) m²/s²
    braking = jnp.maximum(speed2 - lim.v_min**2, 0.0) / (2 * lim.f_max / lim.mass)
    warning = jnp.where(jnp.isfinite(pop), at_reveal - braking, inf)  # +inf: no pair, or never revealed

    at_goal = safe_norm(p_u - scenario.uav_goal[None]) <= cfg.vehicle.goal_tolerance  # (T+1, C)
    arrival = jnp.where(jnp.any(at_goal, 0), jnp.argmax(at_goal, 0), -1)
    arrival = jnp.where(scenario.uav_active, arrival, -1)
    length = jnp.sum(safe_norm(jnp.diff(p_u, axis=0)), 0)
    fuel = jnp.sum(jnp.abs(flight.controls), axis=(-1, -2)) * dt
    truth_at = jnp.ones(reports.received.shape, bool) if truth_at is None else truth_at
    errors = [_tracking_errors(model, track, scenario, reports, truth_at, dim, dt, x, established_after, turn_steps)
              for x in safety.lookahead]

    return Metrics(
        min_horizontal=jnp.where(pair, horiz, inf),
        min_vertical=jnp.where(pair, vert, inf),
        closest_horizontal=jnp.where(pair, jnp.sqrt(h2_at), inf),
        closest_vertical=jnp.where(pair, v_at, inf),
        well_clear_lost=lost & pair,
        min_horizontal_uav=jnp.where(uu, h_uu, inf),
        min_vertical_uav=jnp.where(uu, v_uu, inf),
        box_distance=box,
        popup_distance=pop,
        popup_warning=warning,
        nmac=n_nmac,
        well_clear_loss=n_wcv,
        reached_goal_step=arrival,
        path_length=jnp.where(scenario.uav_active, length, 0.0),
        fuel=jnp.where(scenario.uav_active, fuel, 0.0),
        track_rmse=jnp.stack([e[0] for e in errors]),
        extrapolation_rmse=jnp.stack([e[1] for e in errors]),
        rejected_reports=jnp.zeros(scenario.intruder_active.shape, jnp.int32) if track.rejected is None else
        jnp.where(scenario.intruder_active, jnp.sum(track.rejected, 0), 0),
        turn_probability=_turn_probability(model, track, reports, scenario, established_after),
    )
