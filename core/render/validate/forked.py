"""The validation's parallel work: tasks mapped over one forked process per core (the fits, the references).

Big inputs (MERL tables, HDRIs) reach the workers by inheritance, not by being sent: the caller's module
keeps them in a dict its task function reads, and :func:`forked_map` fills that dict just before the
workers fork and clears it after.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence


def worker_count(requested: int | None, n_tasks: int) -> int:
    """Processes for ``n_tasks`` tasks: ``requested``, or one per CPU core for 0/None; never more than the tasks."""
    n = int(requested) if requested else (os.cpu_count() or 1)
    return max(1, min(n, n_tasks))


def forked_map(function: Callable, tasks: Sequence, workers: int | None, state: dict, **inherited) -> Iterator:
    """Yield ``function(task)`` for every task, in the order they finish.

    ``state`` (the dict ``function`` reads its inputs from) is updated with ``inherited`` while the work
    runs and cleared when it ends or is abandoned. With more than one worker (:func:`worker_count`) and
    the ``fork`` start method (Linux), in a pool of forked processes; otherwise in this process, in
    order. A function whose result depends on its task alone gives the same results either way.
    """
    state.update(inherited)
    try:
        n = worker_count(workers, len(tasks))
        if n > 1 and "fork" in multiprocessing.get_all_start_methods():
            with multiprocessing.get_context("fork").Pool(n) as pool:
                yield from pool.imap_unordered(function, tasks)
        else:
            yield from map(function, tasks)
    finally:
        state.clear()
