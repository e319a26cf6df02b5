"""Work in forked processes: tasks mapped over one process per core (the validation's fits and references,
the library's coats), and single calls run meanwhile.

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


class Later:
    """The result of one call, computed in a forked process meanwhile, or here at once (:func:`forked_call`)."""

    def __init__(self, pool, pending=None, value=None):
        self._pool, self._pending, self._value = pool, pending, value

    def result(self):
        """The call's return value (its exception, raised here); waits for the process if need be."""
        if self._pool is not None:
            pool, self._pool = self._pool, None
            try:
                self._value = self._pending.get()
            finally:
                pool.close()
                pool.join()
        return self._value


def forked_call(function: Callable, *args, fork: bool = True) -> Later:
    """``function(*args)`` in one forked process while the caller goes on; ``.result()`` gives its value.

    Without ``fork`` or the ``fork`` start method it runs here, at once. The arguments and the value
    travel by pickle (keep them to arrays and plain objects). Fork only where no other thread of this
    process may hold a lock the call needs: threads blocked waiting for work are fine.
    """
    if fork and "fork" in multiprocessing.get_all_start_methods():
        pool = multiprocessing.get_context("fork").Pool(1)
        return Later(pool, pool.apply_async(function, args))
    return Later(None, value=function(*args))
