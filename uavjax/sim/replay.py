"""A recording made ready for the replay family: its flights on the step grid, placed.

`scenario.placement` (docs/models.md, "Replay"):
- in_place: the UAV airspace is put where the recording's traffic is: centred on
  `scenario.reference` (lat, lon), or else on the busiest box of the airspace's size, the
  one the most flights pass through within the altitude band (`scenario.band`, m). A
  scenario's intruders are the flights passing through the airspace, within the band,
  during its window, on their real positions.
- transplant: any flight recorded within the band keeps its real turns, climbs, speed
  changes and report timing, and is rotated and translated onto a UAV route like an
  encounter family's intruder (`scenario.sample_one`).

A recording's aircraft are split into flights at gaps over `scenario.flight_gap` s
(`recording.read_recording`). A flight is usable for a window of the horizon when it is
recorded throughout it with no gap over 30 s; `ReplayTraffic.report` counts the flights
no window can use and why. Each usable flight is kept on the step grid over ITS OWN span
only, one after the other (ragged), so memory follows the rows recorded, not the
recording's span: a day of an airport's traffic or two flights a year apart alike. The
vertical coordinate is the ALTITUDE (m), not ENU up: 50 km from the frame's origin the
tangent plane lies 200 m under the ellipsoid. Horizontal: east and north of the ENU frame
about the airspace centre. Each report is snapped to its nearest step, so the grid holds
the recording's own values at the steps that had a report.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba as nb
import numpy as np

from .recording import FLIGHT_GAP, Recording, read_recording

PLACEMENTS = ("in_place", "transplant")
MAX_GRID_BYTES = 8 << 30  # the flights' grid is held in memory while scenarios are sampled
UNUSABLE = ("too_short", "gaps", "outside_band", "not_through_airspace")
_GAP = 30.0  # s: a longer gap between two reports leaves the steps between them without a state


@dataclass(frozen=True, eq=False)
class ReplayTraffic:
    """The usable flights of a recording, each on the step grid over its own span.

    truth: (S, 6) float32 [east m, north m, altitude m, v_east, v_north, v_up m/s], the S
    steps of the F usable flights one after the other; reported: (S,) bool, a recorded
    report at that step; offset, first_step, length: (F,) int, where flight k's steps
    start in `truth`, the step (of the recording's grid) of its first one, and how many;
    member_flight, member_lo, member_hi: (M,) int, the windows flight member_flight may
    be taken in: those starting at steps member_lo .. member_hi-1 (in_place: recorded
    throughout the window and passing through the airspace within the band; transplant:
    recorded throughout it within the band); window_lo: (U,) int and window_count: (U+1,)
    int, the window starts that have a member, as runs (run j starts at window_lo[j] and
    holds window_count[j+1] - window_count[j] starts); reference: (lat deg, lon deg, alt m)
    of the ENU frame (in_place: the airspace centre); report: how many flights were usable
    and why the others were not (JSON-ready).
    """

    truth: np.ndarray
    reported: np.ndarray
    offset: np.ndarray
    first_step: np.ndarray
    length: np.ndarray
    member_flight: np.ndarray
    member_lo: np.ndarray
    member_hi: np.ndarray
    window_lo: np.ndarray
    window_count: np.ndarray
    reference: tuple
    report: dict

    @property
    def n_flights(self) -> int:
        return len(self.offset)

    @property
    def n_windows(self) -> int:
        return int(self.window_count[-1])

    def window(self, flights: np.ndarray, start: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The n steps from `start` of each flight: states (..., n, k, 6) float32 and
        reported (..., n, k); before a flight's span its first state, after it its last,
        never reported (flights (..., k), start (...))."""
        rel = start[..., None, None] - self.first_step[flights][..., None, :] + np.arange(n)[:, None]
        inside = (rel >= 0) & (rel < self.length[flights][..., None, :])
        at = self.offset[flights][..., None, :] + np.clip(rel, 0, self.length[flights][..., None, :] - 1)
        return self.truth[at], self.reported[at] & inside


def left_out(report: dict, zeros: bool = False) -> str:
    """Why flights were not usable, from a `ReplayTraffic.report`: "1 too short, 2 gaps"."""
    return ", ".join(f"{report[k]} {k.replace('_', ' ')}" for k in UNUSABLE if k in report and (zeros or report[k]))


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of an int array (n, k) in lexicographic order, and their counts
    (np.unique(axis=0), by one lexsort)."""
    if not len(a):
        return a, np.zeros(0, np.int64)
    a = a[np.lexsort(a.T[::-1])]
    new = np.r_[True, np.any(a[1:] != a[:-1], 1)]
    return a[new], np.diff(np.r_[np.flatnonzero(new), len(a)])


def busiest_centre(recording: Recording, airspace, band) -> tuple[float, float]:
    """(lat, lon) deg of the centre of the airspace-sized box the most flights pass
    through within the altitude band. Boxes are searched on a grid of a quarter of the
    airspace; where several boxes near the best one tie (aircraft crossing at one point
    pass through every box around it), the centre of the tied ones."""
    import pymap3d

    cell = np.asarray(airspace[:2], float) / 4
    low = np.flatnonzero((recording.altitude >= band[0]) & (recording.altitude <= band[1]))
    if not len(low):
        raise ValueError(f"scenario.band: no aircraft of the recording flies within {tuple(band)} m of altitude")
    cells = np.floor(recording.enu(rows=low)[:, :2] / cell).astype(np.int64)
    visits = np.c_[np.searchsorted(recording.flight, low, side="right") - 1, cells]  # (flight, cell)
    visits = visits[np.r_[True, np.any(visits[1:] != visits[:-1], 1)]]  # a flight stays in a cell for a while
    pairs, _ = _unique_rows(visits)
    corner = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 2)
    boxes = (pairs[:, None, 1:] - corner[None]).reshape(-1, 2)  # a box is named by its lowest cell
    boxes, _ = _unique_rows(np.c_[np.repeat(pairs[:, 0], len(corner)), boxes])  # (flight, box) once each
    names, flights = _unique_rows(boxes[:, 1:])
    best = names[np.argmax(flights)]
    tied = names[(flights == flights.max()) & np.all(np.abs(names - best) <= 4, -1)]
    east, north = (tied.mean(0) + 2) * cell  # lowest cell + 2: the box's centre
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, *recording.reference)
    return float(lat), float(lon)


@nb.njit(cache=True)
def _place(time, state, flight, dt, n, band_lo, band_hi, half_e, half_n, transplant, min_span, bound):
    """Every flight on the step grid over its span, its usable windows; see `prepare`.
    state: (R, 6) [east, north, altitude, v_east, v_north, v_up] of the rows."""
    n_f = len(flight) - 1
    truth = np.empty((bound, 6), np.float32)
    reported = np.zeros(bound, np.bool_)
    offset, first_step, length = np.empty(n_f, np.int64), np.empty(n_f, np.int64), np.empty(n_f, np.int64)
    why = np.zeros(n_f, np.int8)  # 0 usable, 1 too short, 2 gaps, 3 outside the band / the airspace
    stale = np.zeros(n_f, np.int64)
    runs = np.empty((16 + 2 * n_f, 3), np.int64)
    n_runs, at, u = 0, 0, 0
    for f in range(n_f):
        lo, hi = flight[f], flight[f + 1]
        if time[hi - 1] - time[lo] < min_span:
            why[f] = 1
            continue
        # A position equal to the one before is stale (a receiver repeats the last position
        # it decoded until a new one comes): not a report of that instant. Of two reports
        # snapped to one step, the last.
        rows = np.empty(hi - lo, np.int64)
        steps = np.empty(hi - lo, np.int64)
        m = 0
        for r in range(lo, hi):
            if r > lo and state[r, 0] == state[r - 1, 0] and state[r, 1] == state[r - 1, 1]:
                stale[f] += 1
                continue
            s = np.int64(np.rint(time[r] / dt))
            if m and steps[m - 1] == s:
                rows[m - 1] = r
            else:
                rows[m], steps[m] = r, s
                m += 1
        s0, size = steps[0], steps[m - 1] - steps[0] + 1
        grid = np.empty((size, 6))
        valid = np.zeros(size, np.bool_)
        report = np.zeros(size, np.bool_)
        for j in range(m):  # as np.interp between the snapped reports
            r = rows[j]
            k0 = steps[j] - s0
            grid[k0] = state[r]
            valid[k0] = report[k0] = True
            if j + 1 < m:
                q = rows[j + 1]
                x0, x1 = steps[j] * dt, steps[j + 1] * dt
                ok = x1 - x0 <= _GAP
                for g in range(steps[j] + 1, steps[j + 1]):
                    x = g * dt
                    for c in range(6):
                        grid[g - s0, c] = (state[q, c] - state[r, c]) / (x1 - x0) * (x - x0) + state[r, c]
                    valid[g - s0] = ok
        if size < n:
            why[f] = 2
            continue
        whole = np.zeros(size - n + 1, np.bool_)
        member = np.zeros(size - n + 1, np.bool_)
        n_valid, n_in = 0, 0
        for k in range(size):
            inside = valid[k] and band_lo <= grid[k, 2] <= band_hi
            if not transplant:
                inside = inside and abs(grid[k, 0]) <= half_e and abs(grid[k, 1]) <= half_n
            n_valid += valid[k]
            n_in += inside
            if k >= n:
                n_valid -= valid[k - n]
                inside_out = valid[k - n] and band_lo <= grid[k - n, 2] <= band_hi
                if not transplant:
                    inside_out = inside_out and abs(grid[k - n, 0]) <= half_e and abs(grid[k - n, 1]) <= half_n
                n_in -= inside_out
            if k >= n - 1:
                w = k - n + 1
                whole[w] = n_valid == n
                member[w] = whole[w] and (n_in == n if transplant else n_in > 0)
        if not whole.any():
            why[f] = 2
            continue
        if not member.any():
            why[f] = 3
            continue
        truth[at:at + size] = grid.astype(np.float32)
        reported[at:at + size] = report
        offset[u], first_step[u], length[u] = at, s0, size
        w = 0
        while w < len(member):
            if member[w]:
                e = w
                while e < len(member) and member[e]:
                    e += 1
                if n_runs == len(runs):
                    bigger = np.empty((2 * len(runs), 3), np.int64)
                    bigger[:n_runs] = runs
                    runs = bigger
                runs[n_runs, 0], runs[n_runs, 1], runs[n_runs, 2] = u, s0 + w, s0 + e
                n_runs += 1
                w = e
            w += 1
        at += size
        u += 1
    return truth[:at], reported[:at], offset[:u], first_step[:u], length[:u], runs[:n_runs], why, stale


def _union(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The union of the step ranges [lo, hi) as runs: (U,) starts and (U+1,) cumulative
    counts."""
    order = np.argsort(lo, kind="stable")
    lo, hi = lo[order], hi[order]
    reach = np.maximum.accumulate(hi)
    new = np.r_[True, lo[1:] > reach[:-1]]
    starts = lo[new]
    ends = np.maximum.reduceat(hi, np.flatnonzero(new))
    return starts, np.r_[0, np.cumsum(ends - starts)]


@lru_cache(maxsize=4)
def prepare(path: str, reference: tuple, dt: float, horizon: int, placement: str, band: tuple,
            airspace: tuple, flight_gap: float = FLIGHT_GAP) -> ReplayTraffic:
    """Read `path` and place it (module docstring); raises ValueError naming the field when
    no flight can be used, RecordingError when the file cannot be read."""
    recording = read_recording(path, tuple(reference) if reference else None, flight_gap)
    found = placement == "in_place" and not reference
    centre = (*busiest_centre(recording, airspace, band), 0.0) if found else recording.reference
    n = horizon + 1
    steps = int(round(float(recording.time.max()) / dt)) + 1
    # the steps of every flight's span, snapped: the grid `_place` fills at most
    snap = lambda rows: np.rint(recording.time[rows] / dt).astype(np.int64)
    bound = int(np.sum(snap(recording.flight[1:] - 1) - snap(recording.flight[:-1]) + 1))
    if bound * 25 > MAX_GRID_BYTES:
        raise ValueError(f"scenario.recording: its {recording.n_flights} flights span {bound} steps of {dt:g} s, "
                         f"{bound * 25 / 2**30:.3g} GiB on the grid, over the limit of "
                         f"{MAX_GRID_BYTES / 2**30:.3g} GiB: crop the recording to a shorter time or a smaller "
                         f"area, or raise scenario.dt")
    state = np.empty((len(recording.time), 6))
    state[:, :2] = recording.enu(centre)[:, :2]
    state[:, 2], state[:, 3:] = recording.altitude, recording.vel
    half = np.asarray(airspace[:2], float) / 2
    transplant = placement == "transplant"
    min_span = horizon * dt if steps >= n else np.inf
    truth, reported, offset, first_step, length, runs, why, stale = _place(
        recording.time, state, recording.flight, dt, n, float(band[0]), float(band[1]), float(half[0]),
        float(half[1]), transplant, min_span, bound)
    del state
    truth, reported = truth.copy(), reported.copy()  # the usable flights only, not the buffer for all of them
    outside = "outside_band" if transplant else "not_through_airspace"
    counts = np.bincount(why, minlength=4)
    report = {"aircraft": len(recording.names), "tracks": recording.n_flights, "too_short": int(counts[1]),
              "gaps": int(counts[2]), outside: int(counts[3]), "usable": int(counts[0]),
              "stale_reports": int(stale[why == 0].sum())}
    if not len(offset):
        raise ValueError(f"scenario.recording: no flight of {path} is usable for placement {placement} over a "
                         f"horizon of {horizon * dt:g} s (of {recording.n_flights} flights over {steps * dt:g} s: "
                         f"{left_out(report, zeros=True)}; altitude band {tuple(band)} m)")
    window_lo, window_count = _union(runs[:, 1], runs[:, 2])
    report.update(placement=placement, windows=int(window_count[-1]), window_s=horizon * dt, band_m=list(band),
                  reference=list(centre), centre_found=found, format=recording.format,
                  flight_gap_s=flight_gap, span_s=steps * dt)
    return ReplayTraffic(truth, reported, offset, first_step, length, runs[:, 0], runs[:, 1], runs[:, 2],
                         window_lo, window_count, tuple(centre), report)


def replay_traffic(cfg) -> ReplayTraffic:
    """`prepare` for a replay `ScenarioConfig`."""
    return prepare(cfg.recording, tuple(cfg.reference), cfg.dt, cfg.horizon, cfg.placement, tuple(cfg.band),
                   tuple(cfg.airspace), cfg.flight_gap)
