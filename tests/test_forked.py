"""core.forked: tasks in forked processes give what they give here, errors included."""

import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from core.brdf.merl import MerlFormatError
from core.forked import ForkedProcessError, forked_call, forked_map, worker_count

_STATE: dict = {}
needs_fork = pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork here")


def _square_plus_offset(i):
    return i, i * i + _STATE["offset"]


def _pid_and_sum(values):
    return os.getpid(), float(np.sum(values))


def _fails(message):
    raise ValueError(message)


def _dies(code):
    os._exit(code)


def _sleeps(seconds):
    time.sleep(seconds)
    return seconds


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
        with pytest.raises(ValueError, match="no such coat") as raised:
            later.result()
        assert "_fails" in str(raised.value.__cause__)  # the forked process's traceback, as text
        with pytest.raises(ValueError, match="no such coat"):
            later.result()  # asked again: the same error, not None
    else:
        with pytest.raises(ValueError, match="no such coat"):
            forked_call(_fails, "no such coat", fork=False)


def test_worker_count_is_the_request_or_the_cores_and_never_more_than_the_tasks():
    assert worker_count(3, 10) == 3 and worker_count(3, 2) == 2 and worker_count(0, 1) == 1
    assert worker_count(None, 1000) == (os.cpu_count() or 1)


@needs_fork
def test_a_forked_call_whose_process_dies_raises_instead_of_waiting_for_ever():
    # A process killed before it answers (the kernel's out-of-memory killer, say) sends nothing: the
    # caller gets one clear error naming the call and the exit code, not a hang.
    later = forked_call(_dies, 3)
    with pytest.raises(ForkedProcessError, match="_dies.*exit code 3"):
        later.result()


@needs_fork
def test_an_interrupted_wait_stops_the_forked_process():
    # Ctrl-C while waiting for the result: the process is stopped at once, not waited for (it would
    # sleep 60 s).
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    later = forked_call(_sleeps, 60)
    previous = signal.signal(signal.SIGALRM, interrupt)
    started = time.monotonic()
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.3)
        with pytest.raises(KeyboardInterrupt):
            later.result()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert time.monotonic() - started < 10
    assert not [p for p in multiprocessing.active_children() if p.name == "forked _sleeps"]


def _dies_on_three(i):
    if i == 3:
        os._exit(9)
    return i


def _marks_after_a_while(i):
    time.sleep(0.0 if i == 0 else 0.5)
    (Path(_STATE["folder"]) / str(i)).touch()  # the task ran to its end
    return i


def _with_alarm(seconds, run):
    """``run()``, failed by an alarm after ``seconds`` instead of hanging the test run."""
    def hang(signum, frame):
        raise TimeoutError(f"still waiting after {seconds} s")

    previous = signal.signal(signal.SIGALRM, hang)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return run()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@needs_fork
def test_forked_map_raises_when_a_worker_dies_instead_of_waiting_for_ever():
    # multiprocessing.Pool would replace the dead worker and wait for its task's result for ever.
    with pytest.raises(ForkedProcessError, match="_dies_on_three.*ended without a result"):
        _with_alarm(30, lambda: list(forked_map(_dies_on_three, range(6), 2, _STATE, offset=0)))
    assert _STATE == {}


def _bad_merl(path):
    raise MerlFormatError(path, "too short")


@needs_fork
def test_forked_map_raises_a_workers_core_error_with_its_message():
    # An error whose constructor takes its own arguments pickles too (a Pool's result thread would
    # otherwise die unpickling it, and the map wait for ever).
    with pytest.raises(MerlFormatError, match="[ab].binary: too short"):  # whichever task ends first
        _with_alarm(30, lambda: list(forked_map(_bad_merl, ["a.binary", "b.binary"], 2, _STATE)))


@needs_fork
def test_forked_map_left_early_cancels_the_tasks_not_begun(tmp_path):
    # Taking the first result and leaving: the running tasks finish (a worker is never killed mid-send,
    # which can hang the pool), the others are cancelled, and no worker is left behind.
    others = set(multiprocessing.active_children())

    def first():
        results = forked_map(_marks_after_a_while, range(20), 2, _STATE, folder=str(tmp_path))
        value = next(results)
        results.close()
        return value

    assert _with_alarm(30, first) == 0
    # The first, the one running beside it, and those already handed to the workers' queue (it holds a
    # call more than there are workers, refilled as they take them): never the 20.
    assert 1 <= len(list(tmp_path.iterdir())) <= 6
    assert set(multiprocessing.active_children()) <= others and _STATE == {}


class _TwoPartError(Exception):
    def __init__(self, path, problem):  # not rebuilt from its args: does not unpickle
        super().__init__(f"{path}: {problem}")


def _raises_two_part(i):
    raise _TwoPartError(f"file{i}", "broken")


@needs_fork
def test_forked_map_raises_an_error_that_would_not_unpickle_instead_of_hanging():
    with pytest.raises(ForkedProcessError, match="_TwoPartError in a forked process computing _raises_two_part: "
                                                 "file[01]: broken"):
        _with_alarm(30, lambda: list(forked_map(_raises_two_part, range(2), 2, _STATE)))


def _sleeps_then_gives(seconds_and_index):
    time.sleep(seconds_and_index[0])
    return seconds_and_index[1]


@needs_fork
def test_forked_map_interrupted_stops_its_workers_at_once():
    # Ctrl-C while waiting for results: the workers sleeping 60 s are stopped, not waited for.
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    others = set(multiprocessing.active_children())
    previous = signal.signal(signal.SIGALRM, interrupt)
    started = time.monotonic()
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.5)
        with pytest.raises(KeyboardInterrupt):
            list(forked_map(_sleeps_then_gives, [(60, i) for i in range(4)], 2, _STATE))
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert time.monotonic() - started < 20
    assert set(multiprocessing.active_children()) <= others and _STATE == {}
