import os
import tempfile

# Tests run small shapes, where XLA's compile time, not the compiled code's speed, is the
# cost: with LLVM's optimisations off compiles take about a third, and XLA's older fusion
# emitters compile the closed loop's programs in about half the time of the default ones
# (the suite: 1,405 s of test time -> 1,098 s). The benchmarks and `make run`, run on their
# own, keep XLA's defaults: the tests check what the code computes (against references,
# to tolerances that float32 rounding cannot cross; the bit-for-bit checks compare two
# programs of one code generator), not one code generator's last bits.
# Set before jax starts its backend; subprocesses inherit it.
for flag in ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"):
    if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()

import jax

# References (filterpy, scipy, hand calculations) are float64; so are the exactness tests.
jax.config.update("jax_enable_x64", True)
# One compilation cache for the session: the `uavjax eval` subprocesses that run the same
# configuration twice (resume, ctrl-c) load the second compile instead of redoing it.
_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="uavjax-tests-jax-cache-"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
# Recordings read during the tests are cached in a folder of the session, not the user's.
os.environ.setdefault("UAVJAX_CACHE", tempfile.mkdtemp(prefix="uavjax-tests-recordings-"))

import pytest

# `make test` runs the files on every core (pytest-xdist, --dist loadgroup): a file's
# tests stay in one worker, so a module fixture is computed once; files that share a
# session fixture are one group.
SHARED = {"test_convert": "test_relax"}  # relax_run
# The groups that take longest (`--durations`), handed out first (with
# --no-loadscope-reorder, xdist hands groups out in collection order): a long group
# started last would leave the other cores idle while it runs.
SLOWEST = ("test_cli", "test_closed_loop", "test_falsify", "test_relax", "test_readme", "test_fixed", "test_bench",
           "test_imm", "test_horizon", "test_chapter2", "test_replay")


def pytest_collection_modifyitems(items):
    group = lambda item: SHARED.get(item.path.stem, item.path.stem)
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group(item)))
    rank = lambda g: SLOWEST.index(g) if g in SLOWEST else len(SLOWEST)
    order = {id(item): (rank(group(item)), i) for i, item in enumerate(items)}
    items.sort(key=lambda item: order[id(item)])  # stable within a group: its fixtures' order stays


@pytest.fixture(scope="session")
def relax_run():
    """planner=relax through the whole pipeline on 4 small scenarios (compiled once per
    session: test_relax and test_convert share it)."""
    from uavjax.plan.pipeline import run_batch
    from uavjax.sim.scenario import ScenarioConfig
    from uavjax.sim.setup import PlannerConfig, Setup

    scenario = ScenarioConfig(horizon=30, airspace=(900.0, 900.0, 300.0), n_uavs=(3, 3), n_intruders=(1, 3),
                              n_boxes=(1, 2), n_popups=(1, 1), box_size=(60.0, 150.0), popup_reveal=(0.1, 0.5),
                              formation="triangle")
    setup = Setup(scenario=scenario, planner=PlannerConfig(name="relax", step=3, lookahead=15.0, iterations=30,
                                                           restarts=1))
    return setup, jax.device_get(run_batch(setup, jax.random.key(3), 0, 4))
