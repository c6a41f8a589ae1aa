"""The job runner: the pool and Ray give what a plain loop gives, in item order; a job whose
worker is killed runs again, one that kills its worker every time comes back failed."""

import os
import signal

import pytest

from uavjax.app.workers import Backend, run_jobs


def square(x):
    if x == "bad input":
        raise ValueError("x: must be a number")
    if x == "bug":
        return {}["missing"]
    if x == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


ITEMS = [3, "bad input", 5, "bug", 7]


def test_pool_equals_a_loop_with_errors_in_place():
    outcomes = run_jobs(square, ITEMS, Backend("pool", 2))
    assert [o.value for o in outcomes] == [9, None, 25, None, 49]
    assert outcomes[1].error == "ValueError: x: must be a number"  # bad input: the message, no location
    assert outcomes[3].error.startswith("KeyError: 'missing' (test_workers.py:")  # a bug: where it was raised
    assert [o.attempts for o in outcomes] == [1] * 5
    assert run_jobs(square, ITEMS, Backend("serial")) == outcomes


def test_a_killed_worker_is_replaced_and_its_job_retried_once():
    killed = []

    def kill_the_first(index, pid):
        if index == 1 and not killed:
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    seen = []
    outcomes = run_jobs(square, [1, 2, 3, 4, "die", 6], Backend("pool", 2), on_done=seen.append,
                        on_start=kill_the_first)
    assert killed and sorted(o.index for o in seen) == list(range(6))
    assert [o.value for o in outcomes] == [1, 4, 9, 16, None, 36]
    assert outcomes[1].attempts == 2 and outcomes[1].ok
    assert outcomes[4].attempts == 2 and "killed by SIGKILL on each of 2 attempts" in outcomes[4].error
    none = run_jobs(square, ["die"], Backend("pool", 1, retries=0))
    assert none[0].attempts == 1 and not none[0].ok


def test_ray_equals_a_loop():
    pytest.importorskip("ray")
    import sys

    from ray import cloudpickle

    # Ray's workers cannot import this test module by name (uavjax's jobs they can): send it whole
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    outcomes = run_jobs(square, ITEMS, Backend("ray", 2))
    assert outcomes == run_jobs(square, ITEMS, Backend("serial"))


@pytest.mark.parametrize("kwargs, message", [({"name": "slurm"}, "backend: must be one of"),
                                             ({"workers": -1}, "workers: must be >= 0"),
                                             ({"retries": -1}, "retries: must be >= 0")])
def test_bad_backend_names_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Backend(**kwargs)
