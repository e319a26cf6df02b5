"""core.forked: tasks in forked processes give what they give here, errors included."""

import multiprocessing
import os

import numpy as np
import pytest

from core.forked import forked_call, forked_map, worker_count

_STATE: dict = {}
needs_fork = pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork here")


def _square_plus_offset(i):
    return i, i * i + _STATE["offset"]


def _pid_and_sum(values):
    return os.getpid(), float(np.sum(values))


def _fails(message):
    raise ValueError(message)


def test_forked_map_gives_every_task_once_with_the_inherited_state():
    results = dict(forked_map(_square_plus_offset, range(7), 2, _STATE, offset=10))
    assert results == {i: i * i + 10 for i in range(7)}
    assert _STATE == {}  # cleared after


@pytest.mark.parametrize("fork", [pytest.param(True, marks=needs_fork), False])
def test_forked_call_runs_meanwhile_in_another_process_or_here(fork):
    later = forked_call(_pid_and_sum, np.arange(5.0), fork=fork)
    pid, total = later.result()
    assert total == 10.0 and later.result() == (pid, total)  # asking twice gives the same value
    assert (pid != os.getpid()) == fork


@pytest.mark.parametrize("fork", [pytest.param(True, marks=needs_fork), False])
def test_forked_call_raises_the_calls_error(fork):
    if fork:
        later = forked_call(_fails, "no such coat", fork=True)
        with pytest.raises(ValueError, match="no such coat"):
            later.result()
    else:
        with pytest.raises(ValueError, match="no such coat"):
            forked_call(_fails, "no such coat", fork=False)


def test_worker_count_is_the_request_or_the_cores_and_never_more_than_the_tasks():
    assert worker_count(3, 10) == 3 and worker_count(3, 2) == 2 and worker_count(0, 1) == 1
    assert worker_count(None, 1000) == (os.cpu_count() or 1)
