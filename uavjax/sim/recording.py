"""Recorded ADS-B traffic: read in the formats users hold, split into flights, cached.

Formats, detected from the file's columns (docs/models.md, "Recordings"):
- `csv`: timestamp (unix s or ISO 8601; without an offset: UTC), icao24, latitude,
  longitude (deg), altitude (ft), groundspeed (kt), track (deg), vertical_rate (ft/min):
  the columns of OpenSky's REST API and of the `traffic` library's CSV;
- `opensky`: OpenSky's history database state vectors: icao24, lat, lon (deg), velocity
  (m/s), heading (deg), vertrate (m/s), baroaltitude (m), lastposupdate (unix s, the time
  of the POSITION: `time` is when the vector was sampled, up to seconds later) and, when
  present, onground (rows on the ground are dropped);
- `traffic_json`: the `traffic` library's JSON samples, a list of records in the csv
  columns with the timestamp in ms;
and either column set as `.gz` (any of the text forms) or parquet (pyarrow: the `archive`
extra). Rows with NaN, impossible values or a time not after the aircraft's previous row
are dropped and counted. An aircraft's rows are split into FLIGHTS where it was not
reported for over `flight_gap` s, so one aircraft on several days is several flights.

Reading a file is cached (`cache_dir()`): the rows grouped by aircraft, keyed by the
file's path, size and modification time, so a re-run does not parse again and a changed
file is read again.
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numba as nb
import numpy as np

from . import csvscan
from .adsb import FT, KT

FLIGHT_GAP = 600.0  # s without a report that start a new flight (the `traffic` library splits at 10 min)
CACHE_VERSION = 1


@dataclass(frozen=True)
class Format:
    """A column set: the names of the eight columns read, in the order time, icao24,
    latitude, longitude, altitude, ground speed, track, vertical rate; their factors to
    m, m/s, m/s; the on-ground column if any."""

    name: str
    columns: tuple[str, ...]
    altitude_m: float = 1.0
    speed_ms: float = 1.0
    climb_ms: tuple[float, float] = (1.0, 1.0)  # (multiply, divide): the climb in m/s is v * a / b
    onground: str = ""


CSV = Format("csv", ("timestamp", "icao24", "latitude", "longitude", "altitude", "groundspeed", "track",
                     "vertical_rate"), FT, KT, (FT, 60.0))
OPENSKY = Format("opensky", ("lastposupdate", "icao24", "lat", "lon", "baroaltitude", "velocity", "heading",
                             "vertrate"), onground="onground")
FORMATS = (CSV, OPENSKY)
REASONS = ("unparsable", "nan", "impossible_position", "impossible_altitude", "impossible_velocity", "no_icao24",
           "on_ground")
# The bounds of a possible report (2,000 ft below sea level to 80,000 ft, 1,500 kt, 20,000 ft/min), in SI.
MAX_ALTITUDE, MIN_ALTITUDE = 80000 * FT, -2000 * FT
MAX_SPEED, MAX_CLIMB = 1500 * KT, 20000 * FT / 60.0


class RecordingError(ValueError):
    """A recording that cannot be used at all (missing file, columns or rows)."""


@dataclass(frozen=True)
class RecordedTrack:
    """One flight of a recording, in a local ENU frame.

    time: (n,) s since the recording's first kept row; enu: (n, 3) m; vel: (n, 3) m/s.
    """

    icao24: str
    time: np.ndarray
    enu: np.ndarray
    vel: np.ndarray


@dataclass(frozen=True, eq=False)
class Recording:
    """The kept reports of a recording, flight after flight, each flight in time order.

    time: (R,) s since `t0`; lat, lon: (R,) deg; altitude: (R,) m; vel: (R, 3) m/s east,
    north, up; flight: (F+1,) rows of flight k are flight[k]:flight[k+1]; aircraft: (F,)
    each flight's index into `names`, the aircraft's icao24 in order of first report;
    reference: (lat deg, lon deg, alt m), the default ENU frame (the first kept row at 0 m);
    t0: unix s of time 0; rows_read; dropped: rows dropped per reason; format: what the
    file was read as ("csv", "opensky", "traffic_json", with ".gz" or "parquet ...").
    """

    time: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    altitude: np.ndarray
    vel: np.ndarray
    flight: np.ndarray
    aircraft: np.ndarray
    names: tuple
    reference: tuple
    t0: float
    rows_read: int
    dropped: dict = field(default_factory=dict)
    format: str = "csv"

    @property
    def n_flights(self) -> int:
        return len(self.aircraft)

    def icao24(self, k: int) -> str:
        return self.names[int(self.aircraft[k])]

    def enu(self, reference=None, rows=None) -> np.ndarray:
        """(R, 3) m east, north, up of the rows (default: all; else an index or mask) about
        `reference` (default: `self.reference`) on WGS-84; by blocks of rows, to bound
        pymap3d's temporaries (the same values: it works element by element)."""
        import pymap3d

        lat, lon, alt = (a if rows is None else a[rows] for a in (self.lat, self.lon, self.altitude))
        out = np.empty((len(lat), 3))
        for lo in range(0, len(lat), 1 << 20):
            s = slice(lo, lo + (1 << 20))
            out[s] = np.stack(pymap3d.geodetic2enu(lat[s], lon[s], alt[s], *(reference or self.reference)), -1)
        return out

    @property
    def tracks(self) -> tuple[RecordedTrack, ...]:
        """Each flight as a RecordedTrack about `reference` (for small recordings)."""
        enu = self.enu()
        cut = lambda a, k: a[self.flight[k]:self.flight[k + 1]]
        return tuple(RecordedTrack(self.icao24(k), cut(self.time, k), cut(enu, k), cut(self.vel, k))
                     for k in range(self.n_flights))


def cache_dir() -> Path | None:
    """Where read recordings are cached: $UAVJAX_CACHE, else $XDG_CACHE_HOME/uavjax, else
    ~/.cache/uavjax; UAVJAX_CACHE=off (or an empty value) turns the cache off."""
    env = os.environ.get("UAVJAX_CACHE")
    if env is not None:
        return None if env in ("", "off", "0") else Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavjax"


# ---------------------------------------------------------------- reading one file


def _progress(label: str, enabled: bool | None):
    """A rich progress bar on stderr (shown on a terminal) and its update(done, total)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    if enabled is None:
        enabled = sys.stderr.isatty()
    bar = Progress(TextColumn(label), BarColumn(), TextColumn("{task.percentage:>3.0f} %"), TimeRemainingColumn(),
                   disable=not enabled, transient=True)
    task = bar.add_task(label, total=1)
    return bar, lambda done, total: bar.update(task, completed=done, total=total)


def _bytes(path: str, gz: bool, update) -> np.ndarray:
    """The file's bytes (gunzipped when it is gzip), read in blocks."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if not gz:
            buf = np.empty(size, np.uint8)
            view, done = memoryview(buf), 0
            while done < size:
                n = f.readinto(view[done:done + (64 << 20)])
                if not n:
                    break
                done += n
                update(done, 2 * size)
            return buf[:done]
        data = bytearray()
        with gzip.GzipFile(fileobj=f) as z:
            while block := z.read(64 << 20):
                data += block
                update(f.tell(), 2 * size)
        return np.frombuffer(data, np.uint8)


def _timestamp(text: str) -> float:
    """Unix s of a number or an ISO 8601 time (UTC when it has no offset)."""
    try:
        return float(text)
    except ValueError:
        t = datetime.fromisoformat(text.strip())
        return (t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp()


def _flag(text: str) -> float:
    t = text.strip().lower()
    if t in ("true", "t", "1", "false", "f", "0"):
        return float(t[0] in "t1")
    raise ValueError(text)


@dataclass
class _Rows:
    """A file's rows before the checks: values (R, 8) [time s, on ground, lat, lon,
    altitude, speed, track, climb in the format's units] (the columns of `Format`, the
    on-ground flag in icao24's place), unparsable (R,) bool, key (R,)
    uint64 the aircraft (`_Keys`; 0: none)."""

    values: np.ndarray
    unparsable: np.ndarray
    key: np.ndarray


class _Keys:
    """icao24 texts as uint64: up to 8 ASCII bytes packed as the scan packs them, longer
    ones numbered from 2**63."""

    def __init__(self):
        self.long: dict[str, int] = {}
        self.text: dict[int, str] = {}

    def pack(self, text: str) -> int:
        b = text.strip().lower().replace(" ", "").encode()
        if not b:
            return 0
        if len(b) <= 8 and b[0] < 0x80 and b'"' not in b:
            return int.from_bytes(b, "big")
        k = self.long.setdefault(b.decode(), (1 << 63) + len(self.long))
        self.text[k] = b.decode()
        return k

    def pack_all(self, texts: np.ndarray) -> np.ndarray:
        unique, inverse = np.unique(texts.astype(str), return_inverse=True)
        return np.array([self.pack(t) for t in unique], np.uint64)[inverse.ravel()]

    def name(self, k: int) -> str:
        if k < 1 << 63:
            return csvscan.unpack_key(k)
        return self.text[k]


def _format_of(columns, path: str) -> Format:
    cols = set(columns)
    for fmt in FORMATS:
        if set(fmt.columns) <= cols:
            return fmt
    lacks = lambda fmt: ", ".join(c for c in fmt.columns if c not in cols)
    raise RecordingError(f"{path}: not a recording in a known format: it lacks {lacks(CSV)} of the csv columns "
                         f"and {lacks(OPENSKY)} of OpenSky's (docs/models.md, \"Recordings\")")


def _csv_rows(path: str, buf: np.ndarray, keys: _Keys, update) -> tuple[_Rows, Format]:
    import csv

    nl = np.flatnonzero(buf[: 1 << 20] == 10)
    head = int(nl[0]) + 1 if len(nl) else len(buf)
    header_text = bytes(buf[:head]).decode("utf-8-sig", "replace")
    header = next(csv.reader([header_text]), [])
    if not header:
        raise RecordingError(f"{path}: is empty (no header row)")
    header = [h.strip() for h in header]
    fmt = _format_of(header, path)
    kinds = np.zeros(len(header), np.int64)
    slot = np.zeros(len(header), np.int64)
    wanted = {name: k for k, name in enumerate(fmt.columns) if k != 1}
    if fmt.onground in header:
        wanted[fmt.onground] = 1
    for c, name in enumerate(header):
        if name in wanted:
            k = slot[c] = wanted[name]
            kinds[c] = csvscan.TIME if k == 0 else csvscan.FLAG if k == 1 else csvscan.NUMBER
        elif name == fmt.columns[1]:
            kinds[c] = csvscan.KEY
    values, bad, key, line = csvscan.scan(buf, head, kinds, slot, 8, lambda d, t: update(t + d, 2 * t))
    if fmt.onground not in header:
        values[:, 1] = 0.0
    slow = np.flatnonzero((bad != 0) | (key == 0))
    unparsable = np.zeros(len(values), bool)
    index = {name: header.index(name) for name in [*wanted, fmt.columns[1]]}
    parse = [_timestamp, _flag, float, float, float, float, float, float]
    for r in slow:  # Python's parse of what the scan left: empty fields, "nan", quotes, long keys
        end = buf[line[r]:line[r] + (1 << 16)].tobytes().split(b"\n", 1)[0]
        fields = next(csv.reader([end.decode("utf-8", "replace")]), [])
        try:
            text = {name: fields[c] for name, c in index.items()}
        except IndexError:
            unparsable[r] = True
            continue
        key[r] = keys.pack(text[fmt.columns[1]])
        for name, k in wanted.items():
            try:
                values[r, k] = parse[k](text[name])
            except (ValueError, TypeError):
                unparsable[r] = True
    return _Rows(values, unparsable, key), fmt


def _json_rows(path: str, buf: np.ndarray, keys: _Keys) -> tuple[_Rows, Format]:
    try:
        records = json.loads(buf.tobytes())
    except (ValueError, UnicodeDecodeError) as e:
        raise RecordingError(f"{path}: not valid JSON ({str(e).splitlines()[0]})") from None
    if isinstance(records, dict):  # pandas' orient="columns": {column: {row: value}}
        cols = {c: list(v.values()) if isinstance(v, dict) else list(v) for c, v in records.items()}
        records = [dict(zip(cols, vals)) for vals in zip(*cols.values())]
    if not isinstance(records, list) or not records or not isinstance(records[0], dict):
        raise RecordingError(f"{path}: JSON that is not a list of records")
    fmt = _format_of(records[0].keys(), path)
    values = np.zeros((len(records), 8))
    unparsable = np.zeros(len(records), bool)
    texts = np.empty(len(records), object)
    for r, rec in enumerate(records):
        try:
            t = rec[fmt.columns[0]]
            # the traffic library writes its timestamps in ms (pandas' to_json)
            values[r, 0] = _timestamp(t) if isinstance(t, str) else float(t) * (1e-3 if fmt is CSV else 1.0)
            for k in range(2, 8):
                v = rec[fmt.columns[k]]
                values[r, k] = np.nan if v is None else float(v)
            ground = rec.get(fmt.onground) if fmt.onground else None
            values[r, 1] = _flag(ground) if isinstance(ground, str) else float(bool(ground))
        except (KeyError, ValueError, TypeError):
            unparsable[r] = True
        texts[r] = str(rec.get("icao24") or "")
    return _Rows(values, unparsable, keys.pack_all(texts)), fmt


def _parquet_rows(path: str, keys: _Keys) -> tuple[_Rows, Format]:
    try:
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq
    except ImportError:
        raise RecordingError(f"{path}: reading parquet needs pyarrow: pip install 'uavjax[archive]'") from None
    schema = pq.read_schema(path)
    fmt = _format_of(schema.names, path)
    wanted = list(fmt.columns) + ([fmt.onground] if fmt.onground in schema.names else [])
    table = pq.read_table(path, columns=wanted)
    values = np.zeros((table.num_rows, 8))
    for k, name in enumerate(fmt.columns):
        if k == 1:
            continue
        col = table[name]
        if pa.types.is_timestamp(col.type):  # an instant, whatever its zone: its count of units since 1970 UTC
            per_s = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}[col.type.unit]
            values[:, k] = col.cast(pa.int64()).to_numpy(zero_copy_only=False) / per_s
        else:
            values[:, k] = col.to_numpy(zero_copy_only=False).astype(float)
    if fmt.onground in schema.names:
        values[:, 1] = pc.fill_null(table[fmt.onground], False).to_numpy(zero_copy_only=False).astype(float)
    texts = pc.fill_null(table["icao24"].cast("string"), "").to_numpy(zero_copy_only=False)
    return _Rows(values, np.zeros(table.num_rows, bool), keys.pack_all(texts)), fmt


def _read(path: str, progress) -> dict:
    """The arrays of a file's kept rows grouped by aircraft (the cache's content)."""
    bar, update = _progress(f"reading {Path(path).name}", progress)
    with bar:
        keys = _Keys()
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic == b"PAR1":
            rows, fmt = _parquet_rows(path, keys)
            label = f"parquet ({fmt.name})"
        else:
            gz = magic[:2] == b"\x1f\x8b"
            buf = _bytes(path, gz, update)
            if bytes(buf[:64]).lstrip()[:1] in (b"[", b"{"):
                rows, fmt = _json_rows(path, buf, keys)
                label = "traffic_json" if fmt is CSV else "opensky_json"
            else:
                rows, fmt = _csv_rows(path, buf, keys, update)
                label = fmt.name
            label += ".gz" if gz else ""
            del buf
    v = rows.values
    reason = _reasons(v, rows.unparsable, rows.key, fmt.altitude_m, fmt.speed_ms, *fmt.climb_ms)
    dropped = {REASONS[k]: int(n) for k, n in enumerate(np.bincount(reason[reason >= 0], minlength=len(REASONS)))
               if n}
    keep = reason < 0
    ids, first = csvscan.first_seen_ids(rows.key[keep])  # aircraft in order of their first kept row
    names = [keys.name(int(k)) for k in rows.key[keep][first]]
    rows_kept = np.flatnonzero(keep)
    order, starts, stale = _by_aircraft(ids, v[rows_kept, 0], len(names))
    if stale:
        dropped["non_monotonic_time"] = int(stale)
    time, lat, lon, alt, vel = _converted(v, rows_kept[order], fmt.altitude_m, fmt.speed_ms, *fmt.climb_ms)
    return dict(time=time, lat=lat, lon=lon, altitude=alt, vel=vel, aircraft_start=starts, names=names,
                rows_read=len(v), dropped=dropped, format=label)


@nb.njit(cache=True, parallel=True)
def _reasons(v, unparsable, key, altitude_m, speed_ms, climb_mul, climb_div):
    """(R,) int8 the index in REASONS of the first check a row fails, -1: kept."""
    out = np.empty(len(v), np.int8)
    for r in nb.prange(len(v)):
        alt, speed, climb = v[r, 4] * altitude_m, v[r, 5] * speed_ms, v[r, 7] * climb_mul / climb_div
        finite = np.isfinite(v[r, 0])
        for k in range(2, 8):
            finite &= np.isfinite(v[r, k])
        if unparsable[r]:
            out[r] = 0
        elif not finite:
            out[r] = 1
        elif not (abs(v[r, 2]) <= 90 and abs(v[r, 3]) <= 180):
            out[r] = 2
        elif not (MIN_ALTITUDE <= alt <= MAX_ALTITUDE):
            out[r] = 3
        elif not (0 <= speed <= MAX_SPEED and abs(v[r, 6]) <= 360 and abs(climb) <= MAX_CLIMB):
            out[r] = 4
        elif key[r] == 0:
            out[r] = 5
        elif v[r, 1] > 0:
            out[r] = 6
        else:
            out[r] = -1
    return out


@nb.njit(cache=True, parallel=True)
def _converted(v, take, altitude_m, speed_ms, climb_mul, climb_div):
    """time s, lat, lon deg, altitude m, vel (., 3) m/s east, north, up of rows `take`."""
    n = len(take)
    time, lat, lon, alt, vel = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty((n, 3))
    for q in nb.prange(n):
        r = take[q]
        time[q], lat[q], lon[q], alt[q] = v[r, 0], v[r, 2], v[r, 3], v[r, 4] * altitude_m
        gs, track = v[r, 5] * speed_ms, np.radians(v[r, 6])
        vel[q, 0], vel[q, 1], vel[q, 2] = gs * np.sin(track), gs * np.cos(track), v[r, 7] * climb_mul / climb_div
    return time, lat, lon, alt, vel


@nb.njit(cache=True)
def _by_aircraft(ids, time, n_aircraft):
    """(the rows grouped by aircraft in file order, without each row whose time is not
    after its aircraft's last KEPT one; (A+1,) aircraft starts; rows dropped so)."""
    count = np.zeros(n_aircraft + 1, np.int64)
    for r in range(len(ids)):
        count[ids[r] + 1] += 1
    at = np.cumsum(count)[:-1].copy()
    order = np.empty(len(ids), np.int64)
    for r in range(len(ids)):
        order[at[ids[r]]] = r
        at[ids[r]] += 1
    starts = np.zeros(n_aircraft + 1, np.int64)
    out = np.empty(len(ids), np.int64)
    n, lo = 0, 0
    for a in range(n_aircraft):
        hi = lo + count[a + 1]
        last = -np.inf
        for q in range(lo, hi):
            if time[order[q]] > last:
                out[n] = order[q]
                n += 1
                last = time[order[q]]
        starts[a + 1] = n
        lo = hi
    return out[:n].copy(), starts, len(ids) - n


def _key(path: str, st) -> tuple[str, str]:
    h = lambda s: hashlib.sha1(s.encode()).hexdigest()[:16]
    return h(os.path.abspath(path)), h(f"{st.st_size}:{st.st_mtime_ns}:{CACHE_VERSION}")


ARRAYS = ("time", "lat", "lon", "altitude", "vel", "aircraft_start")


def _load_cached(path: str, progress) -> dict:
    st = os.stat(path)
    root = cache_dir()
    if root is None:
        return _read(path, progress)
    file_key, version = _key(path, st)
    here = root / "recordings" / f"{file_key}-{version}"
    try:
        meta = json.loads((here / "meta.json").read_text())
        return {**meta, **{k: np.load(here / f"{k}.npy", mmap_mode="r") for k in ARRAYS}}
    except (OSError, ValueError, KeyError):
        pass
    out = _read(path, progress)
    try:
        tmp = here.with_name(f".incoming-{os.getpid()}-{here.name}")
        tmp.mkdir(parents=True, exist_ok=True)
        for k in ARRAYS:
            np.save(tmp / f"{k}.npy", out[k])
        meta = {k: v for k, v in out.items() if k not in ARRAYS}
        (tmp / "meta.json").write_text(json.dumps({**meta, "path": os.path.abspath(path)}))
        for old in here.parent.glob(f"{file_key}-*"):  # the entries of this file's earlier versions
            shutil.rmtree(old, ignore_errors=True)
        os.replace(tmp, here)
    except OSError:
        pass  # an unwritable cache only costs the next run a parse
    return out


def read_recording(path: str | os.PathLike, reference: tuple[float, float, float] | None = None,
                   flight_gap: float = FLIGHT_GAP, progress: bool | None = None) -> Recording:
    """Read a recording in any of the formats (module docstring), cached; split its
    aircraft into flights at gaps over `flight_gap` s. A missing file, unknown columns or no
    usable row raise RecordingError. The default reference is the first kept row's lat/lon
    at 0 m. The last two recordings read stay in memory (both placements of a run use one)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise RecordingError(f"{path}: cannot be read ({'no such file' if not os.path.exists(path) else 'not a file'})")
    if not flight_gap > 0:
        raise ValueError(f"scenario.flight_gap: must be > 0 s, got {flight_gap!r}")
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns, float(flight_gap))
    recording = _RECENT.pop(key, None) or _recording(path, float(flight_gap), progress)
    _RECENT[key] = recording
    while len(_RECENT) > 2:
        _RECENT.pop(next(iter(_RECENT)))
    if reference is not None:
        recording = dataclasses.replace(recording, reference=tuple(float(x) for x in reference))
    return recording


_RECENT: dict = {}  # (path, size, mtime, flight gap) -> Recording, the last read first


def _recording(path: str, flight_gap: float, progress) -> Recording:
    d = _load_cached(path, progress)
    time = np.asarray(d["time"])
    if not len(time):
        raise RecordingError(f"{path}: no usable rows ({d['rows_read']} read, dropped {d['dropped'] or 'none'})")
    starts = np.asarray(d["aircraft_start"])
    aircraft = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
    split = np.flatnonzero((np.diff(time) > flight_gap) & (aircraft[1:] == aircraft[:-1])) + 1
    flight = np.union1d(starts, split).astype(np.int64)
    first = int(np.argmin(time))
    t0 = float(time[first])
    lat, lon = np.asarray(d["lat"]), np.asarray(d["lon"])
    return Recording(time - t0, lat, lon, np.asarray(d["altitude"]), np.asarray(d["vel"]), flight,
                     aircraft[flight[:-1]], tuple(d["names"]), (float(lat[first]), float(lon[first]), 0.0), t0,
                     int(d["rows_read"]), dict(d["dropped"]), d["format"])


def resample(track_: RecordedTrack, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Truth on a time grid by linear interpolation: (n, 6) [enu, vel] and (n,) valid mask.

    Outside the recorded span, and inside gaps longer than 30 s, the track is invalid.
    """
    t = track_.time
    cols = [np.interp(times, t, track_.enu[:, k]) for k in range(3)]
    cols += [np.interp(times, t, track_.vel[:, k]) for k in range(3)]
    idx = np.clip(np.searchsorted(t, times), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(times), int)
    gap = (t[idx] - t[idx - 1]) if len(t) > 1 else np.full(len(times), np.inf)
    valid = (times >= t[0]) & (times <= t[-1]) & ((gap <= 30.0) | np.isin(times, t))
    return np.stack(cols, axis=-1), valid

