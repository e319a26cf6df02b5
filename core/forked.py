"""Work in forked processes: tasks mapped over one process per core (the validation's fits and references,
the library's coats), and single calls run meanwhile.

Big inputs (MERL tables, HDRIs) reach the workers by inheritance, not by being sent: the caller's module
keeps them in a dict its task function reads, and :func:`forked_map` fills that dict just before the
workers fork and clears it after.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from .errors import CoreError


def worker_count(requested: int | None, n_tasks: int) -> int:
    """Processes for ``n_tasks`` tasks: ``requested``, or one per CPU core for 0/None; never more than the tasks."""
    n = int(requested) if requested else (os.cpu_count() or 1)
    return max(1, min(n, n_tasks))


def forked_map(function: Callable, tasks: Sequence, workers: int | None, state: dict, **inherited) -> Iterator:
    """Yield ``function(task)`` for every task, in the order they finish.

    ``state`` (the dict ``function`` reads its inputs from) is updated with ``inherited`` while the work
    runs and cleared when it ends or is abandoned. With more than one worker (:func:`worker_count`) and
    the ``fork`` start method (Linux), in a pool of forked processes; otherwise in this process, in
    order. A function whose result depends on its task alone gives the same results either way. A
    task's error is raised here; a worker that dies (killed for lack of memory, say) raises
    :class:`ForkedProcessError` instead of leaving the caller waiting for its result. Closed early,
    the map cancels the tasks not yet handed to a worker; keep it in a ``for`` loop or
    ``contextlib.closing`` so that an error closes it at once.
    """
    state.update(inherited)
    try:
        n = worker_count(workers, len(tasks))
        if n > 1 and "fork" in multiprocessing.get_all_start_methods():
            yield from _pool_map(function, tasks, n)
        else:
            yield from map(function, tasks)
    finally:
        state.clear()


def _pool_map(function: Callable, tasks: Sequence, n: int) -> Iterator:
    """:func:`forked_map`'s pool: ``n`` forked workers, results as they finish.

    Left early (an error, an abandoned loop), the tasks not yet begun are cancelled and those running
    finish first; interrupted while it waits (Ctrl-C), it stops the workers at once.
    """
    # concurrent.futures, not multiprocessing.Pool: a Pool replaces a worker that dies and waits for
    # ever for the task it held, and its terminate() can hang on a result a worker it kills was halfway
    # through sending. An executor fails the tasks instead (BrokenProcessPool); for the same reason it
    # kills its workers only when the user interrupts.
    pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork"))
    try:
        futures = [pool.submit(_checked, function, task) for task in tasks]
        for future in as_completed(futures):
            try:
                result = future.result()
            except BrokenProcessPool as exc:
                raise ForkedProcessError(f"a forked process computing {_name(function)} ended without a result "
                                         f"({exc}; killed for lack of memory?): try fewer workers") from exc
            yield result
    except KeyboardInterrupt:  # the user wants out now: the running tasks are not waited for
        _stop_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate ``pool``'s workers, busy or not, and wait until they are gone."""
    # No public way before Python 3.14's terminate_workers (which does not wait for them).
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        process.terminate()
    for process in processes:
        process.join()


def _checked(function: Callable, task):
    """``function(task)`` in a worker. An error that would not unpickle in the caller (the pool would take it
    for a dead worker) comes back as a :class:`ForkedProcessError` naming it."""
    try:
        return function(task)
    except Exception as exc:
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:
            raise ForkedProcessError(f"{type(exc).__name__} in a forked process computing {_name(function)}: "
                                     f"{exc}") from None
        raise


class ForkedProcessError(CoreError):
    """A forked process ended before it gave its result back (killed, e.g. for lack of memory), or its
    error could not be sent back as it was (the message names it)."""


class _RemoteTraceback(Exception):
    """The traceback of an error raised in a forked process, as text (the error's ``__cause__``)."""

    def __str__(self):
        return "\n\n" + self.args[0]


def _call_and_send(connection, function: Callable, args: tuple) -> None:
    """In the forked process: ``function(*args)`` sent back as (True, value, None) or (False, error, traceback)."""
    try:
        message = (True, function(*args), None)
    except BaseException as exc:  # KeyboardInterrupt too: the caller decides what it means
        message = (False, exc, traceback.format_exc())
    try:
        connection.send(message)
    except Exception as exc:  # a value or an error that does not pickle: nothing was written yet
        connection.send((False, ForkedProcessError(f"the result of {_name(function)} could not be sent back from "
                                                   f"its forked process: {exc}"), traceback.format_exc()))
    finally:
        connection.close()


def _name(function: Callable) -> str:
    return getattr(function, "__qualname__", None) or repr(function)


class Later:
    """The result of one call, computed in a forked process meanwhile, or here at once (:func:`forked_call`)."""

    def __init__(self, process=None, connection=None, name: str = "", value=None):
        self._process, self._connection, self._name = process, connection, name
        self._ok, self._value = True, value

    def result(self):
        """The call's return value (its exception, raised here); waits for the process if need be.

        Raises :class:`ForkedProcessError` if the process died before answering; interrupted while
        waiting (KeyboardInterrupt), it stops the process first.
        """
        if self._process is not None:
            process, connection, self._process, self._connection = self._process, self._connection, None, None
            try:
                try:
                    self._ok, self._value, remote = connection.recv()
                except EOFError:  # the process's end of the pipe closed with nothing sent: it died
                    process.join()
                    self._ok, self._value, remote = False, ForkedProcessError(
                        f"the forked process computing {self._name} ended without a result "
                        f"(exit code {process.exitcode}; killed for lack of memory?)"), None
                if remote is not None:
                    self._value.__cause__ = _RemoteTraceback(remote)
            except BaseException:  # interrupted while waiting: the process's work is not wanted any more
                process.terminate()
                raise
            finally:
                connection.close()
                process.join()
        if not self._ok:
            raise self._value
        return self._value


def forked_call(function: Callable, *args, fork: bool = True) -> Later:
    """``function(*args)`` in one forked process while the caller goes on; ``.result()`` gives its value.

    Without ``fork`` or the ``fork`` start method it runs here, at once. The arguments reach the process
    by inheritance; the value (or the error) comes back by pickle (keep it to arrays and plain objects).
    Fork only where no other thread of this process may hold a lock the call needs: threads blocked
    waiting for work are fine. The process is a daemon: it cannot fork processes of its own, and it is
    stopped if this process exits without asking for the result.
    """
    if fork and "fork" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("fork")
        receive, send = context.Pipe(duplex=False)
        process = context.Process(target=_call_and_send, args=(send, function, args), daemon=True,
                                  name=f"forked {_name(function)}")
        process.start()
        send.close()  # the child's copy is then the only one: closed when it exits, answer or not
        return Later(process, receive, _name(function))
    return Later(value=function(*args))
