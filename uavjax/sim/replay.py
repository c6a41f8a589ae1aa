"""A recording made ready for the replay family: its tracks on the step grid, placed.

`scenario.placement` (docs/models.md, "Replay"):
- in_place: the UAV airspace is put where the recording's traffic is: centred on
  `scenario.reference` (lat, lon), or else on the busiest box of the airspace's size, the
  one the most aircraft pass through within the altitude band (`scenario.band`, m). A
  scenario's intruders are the aircraft passing through the airspace, within the band,
  during its window, on their real positions.
- transplant: any track recorded within the band keeps its real turns, climbs, speed
  changes and report timing, and is rotated and translated onto a UAV route like an
  encounter family's intruder (`scenario.sample_one`).

A track is usable for a window of the horizon when it is recorded throughout it with no
gap over 30 s (`adsb.resample`); `ReplayTraffic.report` counts the tracks no window can
use and why. The vertical coordinate is the ALTITUDE (m), not ENU up: 50 km from the
frame's origin the tangent plane lies 200 m under the ellipsoid. Horizontal: east and
north of the ENU frame about the airspace centre. Each report is snapped to its nearest
step, so the grid holds the recording's own values at the steps that had a report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .adsb import RecordedTrack, Recording, read_recording, resample

PLACEMENTS = ("in_place", "transplant")
MAX_GRID_BYTES = 2 << 30  # the truth grid is a constant of the compiled scenario sampler
MAX_MEMBERS = 20_000_000  # window x track flags kept; beyond, every k-th window start


@dataclass(frozen=True, eq=False)
class ReplayTraffic:
    """The usable part of a recording, on the step grid of the scenario family.

    truth: (N, G, 6) [east m, north m, altitude m, v_east, v_north, v_up m/s] of the N
    tracks a window can use, G steps from the recording's first report; reported: (N, G)
    bool, a recorded report at that step; starts: (W,) int the first step of each window
    that has a member; members: (W, N) bool, the tracks a scenario of that window may take
    (in_place: recorded throughout it and passing through the airspace within the band;
    transplant: recorded throughout it within the band); reference: (lat deg, lon deg,
    alt m) of the ENU frame (in_place: the airspace centre); report: how many tracks were
    usable and why the others were not (JSON-ready).
    """

    truth: np.ndarray
    reported: np.ndarray
    starts: np.ndarray
    members: np.ndarray
    reference: tuple
    report: dict


def on_grid(track_: RecordedTrack, dt: float, n_grid: int, altitude: np.ndarray):
    """One track on steps 0 .. n_grid-1 of `dt` s, each report snapped to its nearest step
    (the last one when two share it; stale repeats of the position before dropped): truth
    (G, 6) with the altitude as the vertical, valid (G,), reported (G,), and the number of
    stale rows dropped."""
    # A position equal to the one before is stale (a receiver repeats the last position it
    # decoded until a new one comes): not a report of that instant.
    fresh = np.r_[True, np.any(track_.enu[1:, :2] != track_.enu[:-1, :2], -1)]
    enu = np.concatenate([track_.enu[:, :2], altitude[:, None]], -1)[fresh]
    steps = np.rint(track_.time[fresh] / dt).astype(np.int64)
    last = np.r_[steps[1:] != steps[:-1], True]
    snapped = RecordedTrack(track_.icao24, steps[last] * dt, enu[last], track_.vel[fresh][last])
    truth, valid = resample(snapped, np.arange(n_grid) * dt)
    reported = np.zeros(n_grid, bool)
    reported[steps[last]] = True
    return truth, valid, reported, int(np.sum(~fresh))


def _altitudes(recording: Recording) -> list[np.ndarray]:
    import pymap3d

    return [pymap3d.enu2geodetic(*t.enu.T, *recording.reference)[2] for t in recording.tracks]


def busiest_centre(recording: Recording, airspace, band) -> tuple[float, float]:
    """(lat, lon) deg of the centre of the airspace-sized box the most aircraft pass
    through within the altitude band. Boxes are searched on a grid of a quarter of the
    airspace; where several boxes near the best one tie (aircraft crossing at one point
    pass through every box around it), the centre of the tied ones."""
    import pymap3d

    cell = np.asarray(airspace[:2], float) / 4
    corner = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 2)
    pairs = []  # (aircraft, box): a box is named by its lowest cell
    for t, alt in zip(recording.tracks, _altitudes(recording)):
        low = (alt >= band[0]) & (alt <= band[1])
        cells = np.unique(np.floor(t.enu[low, :2] / cell).astype(np.int64), axis=0)
        boxes = np.unique((cells[:, None, :] - corner[None]).reshape(-1, 2), axis=0)
        pairs.append(boxes)
    boxes = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    if not len(boxes):
        raise ValueError(f"scenario.band: no aircraft of the recording flies within {tuple(band)} m of altitude")
    names, aircraft = np.unique(boxes, axis=0, return_counts=True)
    best = names[np.argmax(aircraft)]
    tied = names[(aircraft == aircraft.max()) & np.all(np.abs(names - best) <= 4, -1)]
    east, north = (tied.mean(0) + 2) * cell  # lowest cell + 2: the box's centre
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, *recording.reference)
    return float(lat), float(lon)


UNUSABLE = ("too_short", "gaps", "outside_band", "not_through_airspace")


def left_out(report: dict, zeros: bool = False) -> str:
    """Why tracks were not usable, from a `ReplayTraffic.report`: "1 too short, 2 gaps"."""
    return ", ".join(f"{report[k]} {k.replace('_', ' ')}" for k in UNUSABLE if k in report and (zeros or report[k]))


def _window_sums(flags: np.ndarray, n: int) -> np.ndarray:
    """Per window start s = 0 .. G-n: the number of flagged steps in [s, s+n)."""
    c = np.concatenate([[0], np.cumsum(flags)])
    return c[n:] - c[:-n]


@lru_cache(maxsize=4)
def prepare(path: str, reference: tuple, dt: float, horizon: int, placement: str, band: tuple,
            airspace: tuple) -> ReplayTraffic:
    """Read `path` and place it (module docstring); raises ValueError naming the field when
    no track can be used, RecordingError when the file cannot be read."""
    recording = read_recording(path, tuple(reference) if reference else None)
    found = placement == "in_place" and not reference
    if found:
        lat, lon = busiest_centre(recording, airspace, band)
        recording = read_recording(path, (lat, lon, 0.0))
    n = horizon + 1
    n_grid = int(round(max(float(t.time[-1]) for t in recording.tracks) / dt)) + 1
    half = np.asarray(airspace[:2], float) / 2
    counts = {"tracks": len(recording.tracks), "too_short": 0, "gaps": 0,
              "outside_band" if placement == "transplant" else "not_through_airspace": 0, "usable": 0,
              "stale_reports": 0}
    kept, flags = [], []
    for t, alt in zip(recording.tracks, _altitudes(recording)):
        if t.time[-1] - t.time[0] < horizon * dt or n_grid < n:
            counts["too_short"] += 1
            continue
        truth, valid, reported, stale = on_grid(t, dt, n_grid, alt)
        whole = _window_sums(valid, n) == n
        in_band = valid & (truth[:, 2] >= band[0]) & (truth[:, 2] <= band[1])
        if placement == "transplant":
            member = whole & (_window_sums(in_band, n) == n)
            why = "outside_band"
        else:
            inside = in_band & np.all(np.abs(truth[:, :2]) <= half, -1)
            member = whole & (_window_sums(inside, n) > 0)
            why = "not_through_airspace"
        if not whole.any():
            counts["gaps"] += 1
        elif not member.any():
            counts[why] += 1
        else:
            counts["usable"] += 1
            counts["stale_reports"] += stale
            if counts["usable"] * n_grid * 24 > MAX_GRID_BYTES:
                raise ValueError(f"scenario.recording: {counts['usable']}+ usable tracks over {n_grid * dt:g} s take "
                                 f"over {MAX_GRID_BYTES / 2**30:.0f} GiB on the {dt:g}-s grid: crop the recording to "
                                 f"a shorter time or a smaller area")
            kept.append((truth.astype(np.float32), reported))
            flags.append(member)
    span = f"{n_grid * dt:g} s"
    if not kept:
        raise ValueError(f"scenario.recording: no track of {path} is usable for placement {placement} over a "
                         f"horizon of {horizon * dt:g} s (of {counts['tracks']} tracks over {span}: "
                         f"{left_out(counts, zeros=True)}; "
                         f"altitude band {tuple(band)} m)")
    members = np.stack(flags, -1)  # (G-n+1, N)
    stride = max(1, math.ceil(members.size / MAX_MEMBERS))
    starts = np.flatnonzero(members.any(-1))[::stride]
    counts.update(placement=placement, windows=int(len(starts)), window_s=horizon * dt,
                  band_m=list(band), reference=list(recording.reference), centre_found=found)
    return ReplayTraffic(
        truth=np.stack([k[0] for k in kept]),
        reported=np.stack([k[1] for k in kept]),
        starts=starts.astype(np.int32),
        members=members[starts],
        reference=tuple(recording.reference),
        report=counts,
    )


def replay_traffic(cfg) -> ReplayTraffic:
    """`prepare` for a replay `ScenarioConfig`."""
    return prepare(cfg.recording, tuple(cfg.reference), cfg.dt, cfg.horizon, cfg.placement, tuple(cfg.band),
                   tuple(cfg.airspace))
