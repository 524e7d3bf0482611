"""Worker processes that stop with their parent: started with signals held, never orphaned.

The report forks a PDF process and figure workers (:mod:`reports.pdf`,
:mod:`reports.html.drawing`). A signal that reaches the parent while it forks one would
raise in the middle of ``Process.start()``, after the fork but before the parent holds the
child's handle, so the parent could not end it: the orphan then kept drawing, held the
terminal's pipes open and never exited. :func:`start` therefore blocks SIGINT and SIGTERM
around the fork (a pending signal is raised right after, with the handle in place), and the
child's :func:`child_signals` installs its own dispositions before it lets signals in:
SIGTERM ends it, Ctrl-C is left to the parent (which ends it), and on Linux it also ends
when the parent dies.
"""

from __future__ import annotations

import contextlib
import signal
from typing import Any

_HELD = {signal.SIGINT, signal.SIGTERM}


def start(process: Any) -> None:
    """``process.start()`` with SIGINT and SIGTERM held until the parent has its handle.

    The mask holds them for this thread only: one that reaches another thread (a queue's
    feeder) still runs the Python handler in this one, possibly inside the fork's at-fork
    callbacks (logging's lock release), where a raised exception is only printed ("Exception
    ignored in: <function _releaseLock>", seen once in a default test run). The handler
    therefore records and does not raise here (:func:`signals.deferred`); the signal is
    raised once the parent holds the child's handle.
    """
    from suspension_study.study.infra import signals

    with signals.deferred():
        if not hasattr(signal, "pthread_sigmask"):
            process.start()
            return
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
        try:
            process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def child_signals() -> None:
    """In a child made by :func:`start`: SIGTERM ends it, SIGINT is ignored, then unblock."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it ends us
    with contextlib.suppress(ValueError):  # the parent's signal watchdog socket is not ours
        signal.set_wakeup_fd(-1)
    end_with_parent()
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)


def end_with_parent() -> None:
    """Linux: have the kernel send SIGTERM when the parent dies (prctl PR_SET_PDEATHSIG)."""
    import sys

    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):  # only a safety net
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)


def end_processes(procs: list) -> None:
    """SIGTERM to each process's group (a worker and the compiler it runs), else to it."""
    import os

    for proc in procs:
        try:
            if os.getpgid(proc.pid) != proc.pid:
                raise ProcessLookupError  # not its own group leader yet
            os.killpg(proc.pid, signal.SIGTERM)
        except OSError:
            proc.terminate()


def end_pool(pool: Any, timeout: float = 5.0) -> None:
    """Stop a :class:`concurrent.futures.ProcessPoolExecutor` now (an interrupt, a failure).

    Its workers get SIGTERM (a task in flight would otherwise run to its end: ``shutdown``
    forgets the processes), the queued tasks are cancelled, and the workers and the pool's
    manager thread are joined (``timeout`` s each). The last matters on the way out of the
    interpreter: CPython's exit hook for these pools wakes every manager thread through a
    pipe that a manager thread still shutting down may close between the hook's check and
    its write ("OSError: [Errno 9] Bad file descriptor", printed as an ignored exception
    after a Ctrl-C; measured once in a default test run, CPython 3.11.7); a finished
    manager thread has closed it, and the hook then skips it.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    end_processes(procs)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(timeout=timeout)
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None and manager.is_alive():
        manager.join(timeout=timeout)


def can_fork() -> bool:
    """Whether worker processes can be forked here."""
    import multiprocessing as mp

    return "fork" in mp.get_all_start_methods()


def _run(target: Any, conn: Any, args: tuple) -> None:
    child_signals()
    target(conn, *args)


class Child:
    """A process forked now (see :func:`start`) running ``target(conn, *args)``, where
    ``conn`` is its end of one pipe; :attr:`conn` is ours. :meth:`close` ends it."""

    def __init__(self, target: Any, *args: Any) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self.conn, theirs = ctx.Pipe()
        self._proc: Any = ctx.Process(target=_run, args=(target, theirs, args), daemon=True)
        start(self._proc)
        theirs.close()

    def recv(self, what: str) -> Any:
        """The next object the child sends.

        Raises
        ------
        RuntimeError
            The child ended without sending one (``what`` names it in the message).
        """
        try:
            return self.conn.recv()
        except EOFError:
            raise RuntimeError(
                f"the {what} process ended without a result (exit code {self._proc.exitcode})"
            ) from None

    def close(self) -> None:
        """End the child (at once if it is still working) and close our end of the pipe."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self.conn.close()
