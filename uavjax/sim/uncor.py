"""The uncorrelated encounter family: an intruder sampled from the MIT LL encounter model
(`encounter_model`), paired with a UAV's route, with its importance weight
(docs/models.md, "Encounter model"; MIT LL's em-pairing-uncor-importancesampling).

One attempt samples an intruder track, a time of closest approach (TCA) in the encounter
window, the intruder's heading relative to the UAV's route in proportion to the relative
speed it gives (rejection), and a horizontal miss distance (HMD) from the proposal bins;
the track is turned to that heading and moved so that at the TCA it passes the UAV's
nominal position at the HMD across the relative velocity. Its altitude is its own: the
vertical miss distance (VMD) is reached by rejection on the proposal's VMD bins. An
attempt is rejected when the track leaves its speed range or goes below ground, when its
VMD is rejected, or when the two begin closer than the minimum initial separation in
both planes. The weight makes weighted estimates those of uniformly random encounters:

    w = ∫₀^{2π} |v_rel(ψ)| dψ · u(HMD) / q(HMD) · 1 / a(VMD)

the encounter rate in a gas of aircraft (the relative speed over all headings, an
elliptic integral), the uniform HMD density over the proposal's, and the inverse of the
VMD's acceptance probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .encounter_model import FT, read_model, resolve_model_file, sample_track


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PairingDraws:
    """How ONE encounter was paired (leading axes when batched).

    target: () int the UAV; tca_step: () int; hmd: () m signed horizontal miss distance;
    vmd: () m intruder altitude minus the UAV's at the TCA; heading: () rad the
    intruder's heading relative to the UAV's route at the TCA; rate: () m/s·rad the
    relative speed integrated over headings; weight: () the encounter's importance
    weight (0 when it could not be paired); attempts: () int; paired: () bool.
    """

    target: jax.Array
    tca_step: jax.Array
    hmd: jax.Array
    vmd: jax.Array
    heading: jax.Array
    rate: jax.Array
    weight: jax.Array
    attempts: jax.Array
    paired: jax.Array


def ellipe(m):
    """E(m) = ∫₀^{π/2} sqrt(1 - m sin²θ) dθ, the complete elliptic integral of the second
    kind (parameter m in [0, 1]), by the arithmetic-geometric mean."""
    m = jnp.clip(m, 0.0, 1.0 - 1e-6)  # E is continuous at 1; the AGM's K is not
    a, b, c2 = jnp.ones_like(m), jnp.sqrt(1.0 - m), m
    total, power = 0.5 * c2, 0.5
    for _ in range(8):
        a, b, c = 0.5 * (a + b), jnp.sqrt(a * b), 0.5 * (a - b)
        power = 2.0 * power
        total = total + power * c**2
    return math.pi / (2.0 * a) * (1.0 - total)


def relative_speed_integral(s0, s1, climb):
    """∫₀^{2π} |v_rel(ψ)| dψ (m/s·rad) for horizontal speeds s0, s1 (m/s), relative heading
    ψ and a relative climb rate `climb` (m/s): 4 sqrt(a) E(4 s0 s1 / a) with
    a = (s0 + s1)² + climb²."""
    a = (s0 + s1) ** 2 + climb**2
    return 4.0 * jnp.sqrt(a) * ellipe(jnp.where(a > 0, 4.0 * s0 * s1 / jnp.where(a > 0, a, 1.0), 0.0))


def relative_speed(s0, s1, climb, psi):
    """|v_rel| (m/s) at relative heading ψ."""
    return jnp.sqrt(jnp.maximum(s0**2 + s1**2 - 2.0 * s0 * s1 * jnp.cos(psi) + climb**2, 0.0))


def draw_heading(key, s0, s1, climb):
    """A relative heading ψ in [-π, π) with density ∝ |v_rel(ψ)|, by rejection."""
    top = jnp.sqrt((s0 + s1) ** 2 + climb**2)

    def body(carry):
        i, _, _ = carry
        k_psi, k_keep = jax.random.split(jax.random.fold_in(key, i))
        psi = jax.random.uniform(k_psi, minval=-math.pi, maxval=math.pi)
        return i + 1, psi, jax.random.uniform(k_keep) * top <= relative_speed(s0, s1, climb, psi)

    _, psi, _ = jax.lax.while_loop(lambda c: ~c[2], body, (0, jnp.zeros(()), jnp.zeros((), bool)))
    return psi


def _bins(edges_ft, proportions):
    """One side's (edges m, bin probabilities) of a symmetric proposal."""
    edges = np.asarray(edges_ft, float) * FT
    p = np.asarray(proportions, float)
    return edges, p / p.sum()


def draw_hmd(key, edges_ft, proportions):
    """(HMD m signed, u/q: the uniform density over the proposal's range over the
    proposal's density there)."""
    edges, p = _bins(edges_ft, proportions)
    k_bin, k_in, k_sign = jax.random.split(key, 3)
    b = jax.random.categorical(k_bin, jnp.log(jnp.asarray(p)))
    lo, hi = jnp.asarray(edges[:-1])[b], jnp.asarray(edges[1:])[b]
    size = lo + (hi - lo) * jax.random.uniform(k_in)
    sign = jnp.where(jax.random.bernoulli(k_sign), 1.0, -1.0)
    density = jnp.asarray(p / np.diff(edges))[b] / 2.0
    return sign * size, (1.0 / (2.0 * edges[-1])) / density


def vmd_acceptance(vmd, edges_ft, proportions):
    """The probability of keeping an encounter of this VMD (m): its bin's proportion over
    the largest; 0 outside the bins."""
    edges, p = _bins(edges_ft, proportions)
    b = jnp.clip(jnp.searchsorted(jnp.asarray(edges), jnp.abs(vmd), side="right") - 1, 0, len(p) - 1)
    inside = jnp.abs(vmd) < edges[-1]
    return jnp.where(inside, jnp.asarray(p / p.max())[b], 0.0)


def _turn(angle):
    """Rotation of [east, north] vectors by `angle` rad clockwise (a heading change)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.array([[c, s], [-s, c]])


def first_accepted(attempt, n: int, max_attempts: int):
    """Rejection sampling for n lanes at once: lane b's result is its FIRST accepted
    attempt j = 0, 1, ... (`attempt(b, j)` -> (accepted, result)), as a sequential
    sampler's, whatever else is in the batch. The attempts are scheduled across the
    lanes: each round the unfinished ones share max(4 n, 64) slots, so the batch costs
    about its mean number of attempts, not its largest. Returns (attempts (n,) int: the
    accepted one's number + 1, found (n,) bool, results batched (n, ...)); a lane with no
    acceptance in `max_attempts` is not found (its result zeros)."""
    slots = max(4 * n, 64)

    def round_(carry):
        next_j, found, done, best = carry
        unfinished = jnp.sum(~done)
        per = jnp.maximum(1, slots // jnp.maximum(unfinished, 1)).astype(jnp.int32)
        s = jnp.arange(slots, dtype=jnp.int32)
        rank = s // per
        b = jnp.argsort(done, stable=True)[jnp.minimum(rank, n - 1)]  # the unfinished lanes first
        j = next_j[b] + s % per
        live = (rank < unfinished) & (j < max_attempts)
        ok, out = jax.vmap(attempt)(b, j)
        ok = ok & live
        first = jax.ops.segment_min(jnp.where(ok, j, max_attempts), b, num_segments=n)
        got = first < max_attempts
        slot = jax.ops.segment_min(jnp.where(ok & (j == first[b]), s, slots), b, num_segments=n)
        new = (first + 1, jax.tree_util.tree_map(lambda a: a[jnp.minimum(slot, slots - 1)], out))
        pick = lambda old, nw: jnp.where(got.reshape((n,) + (1,) * (nw.ndim - 1)), nw, old)
        best = jax.tree_util.tree_map(pick, best, new)
        next_j = jnp.where(done, next_j, next_j + per)
        found = found | got
        return next_j, found, found | (next_j >= max_attempts), best

    shapes = jax.eval_shape(lambda: jax.vmap(attempt)(jnp.zeros(n, jnp.int32), jnp.zeros(n, jnp.int32))[1])
    empty = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    init = (jnp.zeros(n, jnp.int32), jnp.zeros(n, bool), jnp.zeros(n, bool),
            (jnp.full(n, max_attempts, jnp.int32), empty))
    _, found, _, (attempts, results) = jax.lax.while_loop(lambda c: ~jnp.all(c[2]), round_, init)
    return attempts, found, results


def pair(keys, cfg, uav_state, uav_goal, uav_active, aim, draw_step):
    """B scenarios' intruders, each from its own key: TRUE states (B, T+1, 1, 6), active
    (B, 1) and their `PairingDraws` (B,). `aim(state, goal, target, time)`: (position (3,)
    m, velocity (3,) m/s) of UAV `target` of ONE scenario on its nominal route at `time` s;
    `draw_step(key)`: a step of the encounter window (the TCA).

    A scenario's encounter is its first accepted attempt, attempt j drawn from
    fold_in(its key, j) (`first_accepted`).
    """
    model = read_model(resolve_model_file(cfg.model_file))
    T, dt = cfg.horizon, cfg.dt
    min_range, min_dz = (x * FT for x in cfg.initial_separation_ft)
    B = keys.shape[0]

    def lane(key, state, goal, active):
        k_target, k_attempts = jax.random.split(key)
        target = jax.random.categorical(k_target, jnp.where(active, 0.0, -jnp.inf))
        route = goal[target, :2] - state[target, :2]
        return target, jnp.arctan2(route[0], route[1]), k_attempts

    target, own_heading, k_attempts = jax.vmap(lane)(keys, uav_state, uav_goal, uav_active)

    def attempt(b, j):
        """Attempt j of scenario b: (accepted, states (T+1, 6), its draws)."""
        state, goal = uav_state[b], uav_goal[b]
        k_track, k_tca, k_head, k_hmd, k_vmd = jax.random.split(jax.random.fold_in(k_attempts[b], j), 5)
        track = sample_track(k_track, model, T)
        step = draw_step(k_tca)
        nominal, v_uav = aim(state, goal, target[b], step * dt)
        s0, s1 = jnp.linalg.norm(v_uav[:2]), jnp.linalg.norm(track.vel[step, :2])
        climb = track.vel[step, 2] - v_uav[2]
        psi = draw_heading(k_head, s0, s1, climb)
        hmd, hmd_ratio = draw_hmd(k_hmd, cfg.hmd_edges_ft, cfg.hmd_proportions)
        turn = _turn(own_heading[b] + psi - track.heading[step])
        p_h = (track.pos[:, :2] - track.pos[step, :2]) @ turn.T
        v_h = track.vel[:, :2] @ turn.T
        rel = v_h[step] - v_uav[:2]
        across = jnp.array([rel[1], -rel[0]]) / jnp.maximum(jnp.linalg.norm(rel), 1e-9)
        p_h = p_h + nominal[:2] + hmd * across
        states = jnp.concatenate([p_h, track.pos[:, 2:], v_h, track.vel[:, 2:]], -1)
        vmd = track.pos[step, 2] - nominal[2]
        keep = vmd_acceptance(vmd, cfg.vmd_edges_ft, cfg.vmd_proportions)
        start = state[target[b], :3]
        close = (jnp.linalg.norm(states[0, :2] - start[:2]) < min_range) & (jnp.abs(states[0, 2] - start[2]) < min_dz)
        ok = track.valid & (jax.random.uniform(k_vmd) < keep) & ~close
        rate = relative_speed_integral(s0, s1, climb)
        weight = rate * hmd_ratio / jnp.where(keep > 0, keep, 1.0)
        return ok, (states, (step, hmd, vmd, psi, rate, weight))

    attempts, paired, (states, (step, hmd, vmd, psi, rate, weight)) = first_accepted(attempt, B, cfg.max_attempts)
    draws = PairingDraws(target, step, hmd, vmd, psi, rate, jnp.where(paired, weight, 0.0), attempts, paired)
    return states[:, :, None, :], paired[:, None], draws


def model_ownships(keys, cfg):
    """B ownship routes sampled from the model `cfg.ownship_model_file` (`ownship=model`),
    each from its own key: the chord of a track over the horizon, centred on the airspace,
    flown at the track's mean horizontal speed. A track is rejected (and the next drawn,
    `first_accepted`) unless it is valid, its speed lies in `uav_cruise`, its start and end
    altitudes in `uav_altitude` and its chord within the UAV routes' room (0.45 of the
    airspace each side). Returns (start (B, 3) m, goal (B, 3) m, cruise (B,) m/s, found (B,))."""
    model = read_model(resolve_model_file(cfg.ownship_model_file))
    room = 0.45 * min(cfg.airspace[:2])
    low, high = cfg.uav_altitude

    def attempt(b, j):
        track = sample_track(jax.random.fold_in(keys[b], j), model, cfg.horizon)
        start, goal = track.pos[0], track.pos[-1]
        middle = 0.5 * (start[:2] + goal[:2])
        start, goal = start.at[:2].add(-middle), goal.at[:2].add(-middle)
        cruise = jnp.mean(jnp.linalg.norm(track.vel[:, :2], axis=-1))
        ok = (track.valid & (cruise >= cfg.uav_cruise[0]) & (cruise <= cfg.uav_cruise[1])
              & (jnp.linalg.norm(goal[:2]) <= room) & (jnp.minimum(start[2], goal[2]) >= low)
              & (jnp.maximum(start[2], goal[2]) <= high))
        return ok, (start, goal, cruise)

    _, found, (start, goal, cruise) = first_accepted(attempt, keys.shape[0], cfg.max_attempts)
    return start, goal, cruise, found
