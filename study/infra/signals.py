"""SIGINT and SIGTERM: stop promptly, with exit 130/143 and nothing new written.

:func:`install` replaces the handlers of both signals with one that records the signal and
raises :class:`Interrupted` (a ``KeyboardInterrupt``) in the main thread. Code that runs
where an exception can be swallowed (CasADi's Ipopt, which turns an exception raised inside
its callbacks into a solver status) asks :func:`requested` instead; :class:`OutputDir
<study.infra.output.OutputDir>` refuses to move a run into place once a signal was received, so a
swallowed interrupt can never publish a half-finished run.

A Python signal handler only runs between bytecodes, and some C calls take many seconds
(building or JIT-compiling a CasADi function, one long Ipopt evaluation). A watchdog thread,
woken through :func:`signal.set_wakeup_fd`, gives the main thread :data:`GRACE` seconds to
stop on its own; if it has not by then, the watchdog removes the staging folders of the
run (:func:`register_staging`) and ends the process with the signal's exit code. A commit in
progress (:func:`committing`) is finished first, so a folder is never left half moved.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

#: Exit code per signal: 128 + the signal number, as shells report it.
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}

_received: list[int] = []
#: Seconds the main thread has to stop after a signal before the watchdog ends the process.
GRACE = 1.5
_staging: set[Path] = set()
_commit_lock = threading.RLock()
_handled = threading.Event()
_watchdog: list[threading.Thread] = []
_published = False


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 130)


_deferred: list[bool] = []


def _handler(signum: int, frame: Any) -> None:
    _received.append(signum)
    if not _deferred:
        raise Interrupted(signum)


@contextlib.contextmanager
def deferred():
    """Record signals without raising inside the block; raise :class:`Interrupted` after it.

    For code that polls :func:`requested` itself (Ipopt's iteration callback), where an
    exception raised by the handler would be caught by CasADi and turned into a solver
    status and a warning.
    """
    _deferred.append(True)
    try:
        yield
    finally:
        _deferred.pop()
        check()  # replaces the KeyboardInterrupt of a stopped solver by the signal's own


def install(watchdog: bool = True) -> None:
    """Route SIGINT and SIGTERM to :class:`Interrupted` (main thread only).

    With ``watchdog`` (the command line), also start the thread that ends the process when
    the main thread is stuck in a long C call (see the module docstring).
    """
    if watchdog and not _watchdog:  # first, so that the handlers are the last step
        r, w = socket.socketpair()
        r.setblocking(True)
        w.setblocking(False)
        signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
        t = threading.Thread(target=_watch, args=(r, w), name="signal-watchdog", daemon=True)
        t.start()
        _watchdog.append(t)
    for sig in EXIT_CODES:
        signal.signal(sig, _handler)


def _watch(r: socket.socket, w: socket.socket) -> None:
    while True:
        data = r.recv(64)
        sigs = [b for b in data if b in EXIT_CODES]
        if not sigs:
            continue
        deadline = time.monotonic() + GRACE
        while time.monotonic() < deadline:
            if _handled.wait(0.05):
                return  # the main thread stopped on its own
        with _commit_lock:
            for path in list(_staging):
                shutil.rmtree(path, ignore_errors=True)
            name = signal.Signals(sigs[0]).name
            what = "its output was already in place" if _published else "nothing new written"
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.write(f"study: interrupted ({name}); {what}\n")
                sys.stderr.flush()
            os._exit(EXIT_CODES[sigs[0]])


def published() -> None:
    """A run was moved into place (the watchdog's message must not deny it)."""
    global _published
    _published = True


def handled() -> None:
    """The main thread has stopped after a signal (its cleanup is done)."""
    _handled.set()


def register_staging(path: Path) -> None:
    """A staging folder to remove if the watchdog has to end the process."""
    _staging.add(path)


def unregister_staging(path: Path) -> None:
    _staging.discard(path)


def committing() -> threading.RLock:
    """Held while a run is moved into place; the watchdog waits for it."""
    return _commit_lock


def requested() -> int | None:
    """The first signal received since :func:`install` or :func:`reset`, else None."""
    return _received[0] if _received else None


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received (even if it was swallowed)."""
    if _received:
        raise Interrupted(_received[0])


def reset() -> None:
    """Forget received signals (tests, and the in-process runs of ``study run``)."""
    _received.clear()


def exit_code(exc: BaseException) -> int:
    """130 for SIGINT / KeyboardInterrupt, 143 for SIGTERM."""
    return exc.exit_code if isinstance(exc, Interrupted) else 130
