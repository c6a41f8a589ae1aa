"""The benchmarks still run and end with their key=value line (tiny sizes; no timing asserted)."""

import jax

from uavjax.bench import eval as eval_bench
from uavjax.bench import grid as grid_bench
from uavjax.bench import proofs as proofs_bench
from uavjax.bench import tracking as tracking_bench
from uavjax.bench import verify as verify_bench


def last_line(capsys):
    return capsys.readouterr().out.strip().splitlines()[-1]


def test_tracking_bench_matches_filterpy_and_reports_a_ratio(capsys):
    with jax.enable_x64(False):  # the benchmark's own setting: float32
        tracking_bench.main(["--scenarios", "30", "--reference", "10", "--reports", "20", "--repeats", "1"])
    line = last_line(capsys)
    assert line.startswith("ratio=")
    fields = dict(kv.split("=") for kv in line.split())
    assert float(fields["max_err_m"]) < 1e-3
    assert float(fields["imm_max_err_m"]) < 1e-2 and float(fields["imm_ratio"]) > 0  # float32 vs filterpy's float64


def test_eval_bench_reports_a_ratio(capsys):
    with jax.enable_x64(False):
        eval_bench.main(["--sizes", "8", "--chunk", "8", "--reference", "2"])
    line = last_line(capsys)
    assert line.startswith("ratio=") and "per_s_8=" in line


def test_verify_bench_agrees_with_plain_and_reports_a_ratio(capsys):
    verify_bench.main(["--seeds", "1", "--vehicles", "1"])
    line = last_line(capsys)
    assert line.startswith("ratio=")
    fields = dict(kv.split("=") for kv in line.split())
    assert fields["exact_violations"] == "0" and fields["plain_timeouts"] == "0"


def test_proofs_bench_checks_its_proofs_and_reports_a_ratio(capsys, tmp_path):
    proofs_bench.main(["--seeds", "1", "--no-coupled", "--out", str(tmp_path)])
    line = last_line(capsys)
    assert line.startswith("ratio=")
    assert dict(kv.split("=") for kv in line.split())["valid"] == "1/1"


def test_grid_bench_agrees_with_scipy_certifies_and_reports_a_ratio(capsys):
    grid_bench.main(["--grids", "16", "--rows", "60", "--cols", "90", "--methods", "dp"])
    fields = dict(kv.split("=") for kv in last_line(capsys).split())
    assert fields["dbvf_equal"] == "True" and fields["certificate_8M"] == "optimal"
    assert fields["online_uncertified"] == "0" and "ratio" in fields


def test_warmstart_bench_agrees_with_cold_and_reports_a_ratio(capsys):
    from uavjax.bench import warmstart as warmstart_bench

    with jax.enable_x64(False):  # the benchmark's own setting: float32
        warmstart_bench.main(["--instances", "1", "--vehicles", "1", "--batch", "2", "--iterations", "30",
                              "--restarts", "1"])
    line = last_line(capsys)
    assert line.startswith("ratio=")
    fields = dict(kv.split("=") for kv in line.split())
    assert {"feasible_frac", "median_gap", "relax_per_s", "wall_ratio", "ceiling", "repair_s"} <= set(fields)


def test_relax_bench_reports_a_ratio_and_the_plans_quality(capsys):
    from uavjax.bench import relax as relax_bench

    with jax.enable_x64(False):  # the benchmark's own setting: float32
        relax_bench.main(["--instances", "1", "--vehicles", "2", "--batch", "2", "--iterations", "15"])
    line = last_line(capsys)
    assert line.startswith("ratio=")
    fields = dict(kv.split("=") for kv in line.split())
    assert {"feasible_frac", "median_gap", "plans_per_s", "scip_per_s", "instances", "candidates", "lp_iterations",
            "lp_agree"} <= set(fields)
    # Newton steps per LP, the mean: 4 starts × (15 cold + 7 warm) in the approach, the kept path's 5 earlier
    # rounds × 7, the joint solve's 10, over 4 × 2 + 5 + 1 LPs
    assert fields["lp_iterations"] == f"{(4 * (15 + 7) + 5 * 7 + 10) / 14:.1f}" and fields["candidates"] == "14"
    assert fields["lp_agree"] == "1.00"  # the flag is the exact check's verdict


def test_encounters_bench_agrees_with_numpy_and_reports_a_ratio(capsys):
    from uavjax.bench import encounters as encounters_bench

    with jax.enable_x64(False):  # the benchmark's own setting: float32
        encounters_bench.main(["--tracks", "16", "--reference", "2", "--seconds", "20", "--repeats", "1"])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("ratio=") and "numpy_tracks_per_s=" in last
