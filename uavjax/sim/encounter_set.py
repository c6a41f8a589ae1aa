"""Encounter sets another tool generated: MIT LL's encounter generation tool's trajectory
files (em-pairing-uncor-importancesampling, `outputTrajectories = 1`) and their weights,
as the `encounter_set` scenario family (docs/models.md, "Encounter model").

A set is a folder of `ID.txt` files, one encounter each: rows `NAME, east, north, alt,
hdg, speed, dh, time` (ft, ft, ft AGL, rad from north clockwise, ft/s airspeed, ft/s
vertical rate, s) for the OWNSHIP and the INTRUDER, after two header lines; and the
weights in `metaData.mat` (MIT LL's `enc_metadata`, fields `id` and `w`) or
`metadata.csv` (columns `id`, `w`). Without either every encounter counts alike. The UAV
flies the ownship's part: its route is the ownship's start to its end at the ownship's
mean horizontal speed, centred on the airspace; the intruder flies its track as given.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

FT = 0.3048
COLUMNS = ("NAME", "east", "north", "alt", "hdg", "speed", "dh", "time")


class EncounterSetError(ValueError):
    """A set that cannot be used: the message names `scenario.encounter_set` and why."""


@dataclass(frozen=True, eq=False)
class EncounterSet:
    """ids: (N,) int; ownship, intruder: (N, S, 6) [east m, north m, altitude m AGL,
    v_east, v_north, v_up m/s] on the 1-s grid from 0 s; weight: (N,); weights: where the
    weights came from."""

    ids: np.ndarray
    ownship: np.ndarray
    intruder: np.ndarray
    weight: np.ndarray
    weights: str


def _bad(path, why):
    return EncounterSetError(f"scenario.encounter_set: {path}: {why}")


def _aircraft(path: str, rows: list[list[str]], name: str, seconds: int) -> np.ndarray:
    mine = [r for r in rows if r[0].strip().upper() == name]
    if len(mine) < 2:
        raise _bad(path, f"has no {name} trajectory")
    try:
        a = np.array([[float(x) for x in r[1:8]] for r in mine])
    except (ValueError, IndexError):
        raise _bad(path, f"a {name} row is not {len(COLUMNS)} numbers after the name") from None
    t = a[:, 6]
    if np.any(np.diff(t) <= 0):
        raise _bad(path, f"the {name} times do not increase")
    if t[0] > 0 or t[-1] < seconds:
        raise _bad(path, f"the {name} covers {t[0]:g}-{t[-1]:g} s, the horizon needs 0-{seconds} s: set "
                         f"scenario.horizon <= {math.floor(t[-1])}")
    grid = np.arange(seconds + 1, dtype=float)
    col = lambda k: np.interp(grid, t, a[:, k])
    speed, climb = col(4), col(5)
    horizontal = np.sqrt(np.maximum(speed**2 - climb**2, 0.0))
    hdg = np.unwrap(a[:, 3])
    heading = np.interp(grid, t, hdg)
    return np.stack([col(0) * FT, col(1) * FT, col(2) * FT, horizontal * np.sin(heading) * FT,
                     horizontal * np.cos(heading) * FT, climb * FT], -1)


def _weights(folder: str, ids: np.ndarray) -> tuple[np.ndarray, str]:
    mat, table = os.path.join(folder, "metaData.mat"), os.path.join(folder, "metadata.csv")
    if os.path.exists(mat):
        import scipy.io

        try:
            meta = scipy.io.loadmat(mat, squeeze_me=True, struct_as_record=False)["enc_metadata"]
        except (KeyError, ValueError, NotImplementedError) as e:
            raise _bad(mat, f"not MIT LL's metadata (a struct enc_metadata with fields id and w): {e}") from None
        entries = np.atleast_1d(meta)
        found = {int(e.id): float(e.w) for e in entries} if len(entries) and hasattr(entries[0], "w") else {}
        source = "metaData.mat"
    elif os.path.exists(table):
        with open(table, newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or not {"id", "w"} <= set(reader.fieldnames):
                raise _bad(table, "needs the columns id and w")
            try:
                found = {int(r["id"]): float(r["w"]) for r in reader}
            except ValueError:
                raise _bad(table, "an id or w is not a number") from None
        source = "metadata.csv"
    else:
        return np.ones(len(ids)), "none: every encounter counts alike"
    missing = [int(i) for i in ids if int(i) not in found]
    if missing:
        raise _bad(folder, f"{source} has no weight for encounter(s) {missing[:5]}")
    w = np.array([found[int(i)] for i in ids])
    if not np.all(np.isfinite(w) & (w >= 0)) or not w.sum() > 0:
        raise _bad(folder, f"{source}: weights must be finite, >= 0 and not all 0")
    return w, source


@lru_cache(maxsize=4)
def read_encounter_set(folder: str, seconds: int) -> EncounterSet:
    """The set in `folder`, each encounter's first `seconds` s on the 1-s grid."""
    if not os.path.isdir(folder):
        raise EncounterSetError(f"scenario.encounter_set: {folder!r} is not a folder of MIT LL trajectory files")
    names = sorted((n for n in os.listdir(folder) if n.endswith(".txt") and n[:-4].isdigit()),
                   key=lambda n: int(n[:-4]))
    if not names:
        raise _bad(folder, "holds no encounter file (ID.txt, MIT LL's trajectory format)")
    own, intruder = [], []
    for name in names:
        path = os.path.join(folder, name)
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and r[0].strip().upper() in ("OWNSHIP", "INTRUDER")]
        own.append(_aircraft(path, rows, "OWNSHIP", seconds))
        intruder.append(_aircraft(path, rows, "INTRUDER", seconds))
    ids = np.array([int(n[:-4]) for n in names])
    weight, source = _weights(folder, ids)
    return EncounterSet(ids, np.stack(own), np.stack(intruder), weight, source)


def routes(data: EncounterSet):
    """Each encounter's UAV route as the ownship flies it: (start (N, 3) m, goal (N, 3) m,
    cruise (N,) m/s), the horizontal centred on the airspace's centre, and the horizontal
    shift (N, 2) m applied to both aircraft."""
    start, goal = data.ownship[:, 0, :3], data.ownship[:, -1, :3]
    shift = -0.5 * (start[:, :2] + goal[:, :2])
    move = np.concatenate([shift, np.zeros((len(shift), 1))], -1)
    cruise = np.mean(np.linalg.norm(data.ownship[..., 3:5], axis=-1), axis=1)
    return start + move, goal + move, cruise, shift


def check(cfg) -> EncounterSet:
    """Read the set of an `encounter_set` ScenarioConfig and check that a UAV can fly each
    ownship's route (speed, extent, altitude); errors name the field and the encounter."""
    data = read_encounter_set(cfg.encounter_set, cfg.horizon)
    start, goal, cruise, _ = routes(data)
    v = cfg.vehicle
    half = 0.5 * np.asarray(cfg.airspace, float)
    for i, enc in enumerate(data.ids):
        if not v.v_min <= cruise[i] <= v.v_max:
            raise _bad(cfg.encounter_set, f"encounter {enc}'s ownship flies at {cruise[i]:.1f} m/s, outside the "
                                          f"UAV's speed limits [{v.v_min:g}, {v.v_max:g}] m/s (scenario.vehicle)")
        if np.any(np.abs(np.stack([start[i, :2], goal[i, :2]])) > half[:2]):
            raise _bad(cfg.encounter_set, f"encounter {enc}'s ownship route does not fit the airspace "
                                          f"{tuple(cfg.airspace)} m (scenario.airspace)")
        if not (0 <= min(start[i, 2], goal[i, 2]) and max(start[i, 2], goal[i, 2]) <= cfg.airspace[2]):
            raise _bad(cfg.encounter_set, f"encounter {enc}'s ownship flies at {start[i, 2]:.0f}-{goal[i, 2]:.0f} m, "
                                          f"outside the airspace's 0-{cfg.airspace[2]:g} m (scenario.airspace)")
    return data
