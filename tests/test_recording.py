"""The compiled CSV scan against Python's own parse: every number it reads is float() of the
text, every time datetime's; what it cannot read exactly it flags. Flights split at gaps."""

from datetime import datetime, timedelta, timezone

import numpy as np

from uavjax.sim import csvscan
from uavjax.sim.recording import read_recording

HEADER = "timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"


def scan_text(lines, kinds):
    """The scan of rows "row,<line>": a first column skipped, so that no row is blank."""
    buf = np.frombuffer(("h\n" + "".join(f"row,{t}\n" for t in lines)).encode(), np.uint8)
    kinds = np.asarray([csvscan.SKIP, *kinds], np.int64)
    values, bad, key, line = csvscan.scan(buf, 2, kinds, np.arange(len(kinds)) - 1, len(kinds) - 1)
    assert len(values) == len(lines)
    return values, bad, key, line


def test_numbers_are_pythons_floats_or_flagged():
    rng = np.random.default_rng(0)
    texts = []
    for _ in range(4000):
        x = rng.choice([rng.normal(0, 1e3), rng.uniform(-180, 180), rng.integers(-10**6, 10**6), rng.normal(0, 1e-4)])
        texts.append(f"{x:.{rng.integers(0, 17)}f}")
    texts += [repr(x) for x in rng.normal(0, 1e5, 500)]  # 17 significant digits: some past the exact path
    texts += ["", "nan", "1e5", "-", ".", "1.2.3", " 42 ", "+7", "0.1", "-0.0", "00012.50", "9007199254740993",
              "123456789012345678", "1" * 19, '"5"']
    values, bad, key, line = scan_text(texts, [csvscan.NUMBER])
    flagged = bad != 0
    for t, v, f in zip(texts, values[:, 0], flagged):
        try:
            exact = float(t)
        except ValueError:
            assert f, t
            continue
        if not f:
            assert v == exact and np.signbit(v) == np.signbit(exact), (t, v, exact)
    digits = [len(t.strip().lstrip("+-").replace(".", "").lstrip("0")) for t in texts]
    plain = [all(c in "+-.0123456789 " for c in t) and t.count(".") <= 1 and any(c.isdigit() for c in t) for t in texts]
    # every plain decimal of up to 15 significant digits (a recording's values) is read exactly
    assert not any(f for f, d, p in zip(flagged, digits, plain) if p and d <= 15)
    assert sum(p and d <= 15 for d, p in zip(digits, plain)) > 3000


def test_times_are_datetimes_instants_or_flagged():
    rng = np.random.default_rng(1)
    texts, expected = [], []
    for _ in range(2000):
        t = datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(seconds=float(rng.uniform(-1e9, 4e9)))
        t = t.replace(microsecond=int(rng.integers(0, 10**6)) if rng.random() < 0.5 else 0)
        zone = timezone(timedelta(minutes=int(rng.integers(-12 * 60, 14 * 60))))
        text = t.astimezone(zone).isoformat(sep=rng.choice(["T", " "]), timespec=rng.choice(["seconds", "microseconds",
                                                                                              "milliseconds"]))
        if rng.random() < 0.2:
            text = text[:-6] + "Z" if zone.utcoffset(None) == timedelta(0) else text
        texts.append(text)
        expected.append(datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp())
    texts += ["2024-01-02 03:04", "2024-01-02T03:04:05", "1700000000.25"]  # no seconds; no zone: UTC; a number
    expected += [datetime(2024, 1, 2, 3, 4, tzinfo=timezone.utc).timestamp(),
                 datetime(2024, 1, 2, 3, 4, 5, tzinfo=timezone.utc).timestamp(), 1700000000.25]
    values, bad, _, _ = scan_text(texts, [csvscan.TIME])
    assert not bad.any(), [t for t, b in zip(texts, bad) if b][:5]
    np.testing.assert_array_equal(values[:, 0], expected)
    values, bad, _, _ = scan_text(["2024-13-02 03:04:05", "2024-01-02 03:04:05.1234567", "yesterday"],
                                  [csvscan.TIME])
    assert bad.all()


def test_keys_pack_and_rows_short_of_fields_are_flagged():
    values, bad, key, _ = scan_text(["1, A2cfd5 ,2", "2,,3", "3", "4,\"q,q\",5", "5,abcdefghi,6"],
                                    [csvscan.NUMBER, csvscan.KEY, csvscan.NUMBER])
    assert csvscan.unpack_key(key[0]) == "a2cfd5" and (key[1:] == 0).all()  # empty, absent, quoted, 9 bytes
    assert list(bad) == [0, 0, 4, 0, 0] and values[3, 2] == 5.0  # the quoted comma is inside its field


def test_an_aircraft_is_split_into_flights_at_gaps(tmp_path):
    rows = [f"{t},abc123,39.1,{-84.4 + t * 1e-5},1000,100,90,0" for t in [*range(0, 100), *range(800, 900),
                                                                           *range(1000, 1100)]]
    rows += [f"{t},def456,39.2,-84.4,1000,100,90,0" for t in range(50, 60)]
    path = tmp_path / "r.csv"
    path.write_text(HEADER + "\n".join(rows) + "\n")
    rec = read_recording(path)  # default gap 600 s: 700 s splits, 100 s does not
    assert [rec.icao24(k) for k in range(rec.n_flights)] == ["abc123", "abc123", "def456"]
    np.testing.assert_array_equal(np.diff(rec.flight), [100, 200, 10])
    assert read_recording(path, flight_gap=50.0).n_flights == 4
