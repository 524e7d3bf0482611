"""Execution back-ends of the Monte Carlo chunks: this process, local processes, Dask; progress."""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import sys
import time
import uuid
from collections.abc import Callable
from typing import Any, TextIO

import pandas as pd

from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra import forking
from suspension_study.study.montecarlo.evaluation import (
    ChunkTask,
    WorkerPayload,
    _dask_evaluate,
    _init_worker,
    _one_line,
    _worker_evaluate,
    evaluate_chunk,
)


class Progress:
    """A one-line progress bar on stderr: samples done / n, rate, time left.

    On a terminal the line is redrawn in place; otherwise a line is printed at most every
    10 s (and at the end).
    """

    def __init__(
        self, total: int, done: int = 0, stream: TextIO | None = None, enabled: bool = True
    ):
        self.total = total
        self.done = done
        self.start_done = done
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.last = -math.inf
        self.width = 0

    def restart(self) -> None:
        """Start the clock now (after the set-up), for the rate and the time left."""
        self.t0 = time.monotonic()

    def line(self) -> str:
        """The current progress text."""
        elapsed = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.nan
        frac = self.done / self.total if self.total else 1.0
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        eta = "--:--" if not math.isfinite(left) else _hms(left)
        return (
            f"montecarlo [{bar}] {self.done}/{self.total} samples {100 * frac:3.0f}%  "
            f"{rate:.1f} samples/s  {_hms(elapsed)} elapsed, {eta} left"
        )

    def update(self, k: int) -> None:
        """Count ``k`` more samples done."""
        self.done += k
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            text = self.line()
            self.stream.write("\r" + text.ljust(self.width))
            self.width = max(self.width, len(text))
            self.stream.flush()
        elif now - self.last >= 10.0 or self.done >= self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        """End the line."""
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _hms(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _chunk_failure(task: ChunkTask, exc: BaseException) -> str:
    return (
        f"chunk {task.index} (samples {task.start}-{task.stop - 1}) could not be evaluated "
        f"({_one_line(exc)}); the finished chunks are kept: fix the cause and run the same "
        "command with --resume"
    )


def _run_serial(
    payload: WorkerPayload,
    tasks: list[ChunkTask],
    on_result: Callable[[ChunkTask, pd.DataFrame], None],
) -> None:
    for task in tasks:
        try:
            df = evaluate_chunk(payload, task)
        except Exception as exc:
            raise RunFailed(_chunk_failure(task, exc)) from exc
        on_result(task, df)


def _run_processes(
    payload: WorkerPayload,
    tasks: list[ChunkTask],
    workers: int,
    on_result: Callable[[ChunkTask, pd.DataFrame], None],
) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # fork (POSIX) starts workers at once with the compiled Functions already loaded; where
    # it is not available, spawn pickles the payload (CasADi serialisation, re-JIT on load).
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    ex = ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(payload,)
    )
    try:
        futures = {ex.submit(_worker_evaluate, t): t for t in tasks}
        for fut in as_completed(futures):
            task = futures.pop(fut)
            try:
                df = fut.result()
            except BrokenProcessPool as exc:
                raise RunFailed(
                    f"a worker process died ({exc}); the finished chunks are kept: run the "
                    "same command with --resume"
                ) from None
            except Exception as exc:
                raise RunFailed(_chunk_failure(task, exc)) from exc
            on_result(task, df)
    except BaseException:
        forking.end_pool(ex)
        raise
    ex.shutdown(wait=True)


#: Seconds every wait on a Dask scheduler may take: connecting, its handshake, a worker to
#: join, the client's shutdown (``--scheduler-timeout``).
SCHEDULER_TIMEOUT = 10.0
#: Largest first message a Dask scheduler sends (its handshake is some 100 bytes).
_HANDSHAKE_MAX = 1 << 16


def probe_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT) -> str:
    """Check that ``address`` is a Dask scheduler, within ``timeout`` s; return the address.

    A scheduler sends its handshake (a length-prefixed message naming its pickle protocol)
    as soon as it accepts a connection; this reads it with a plain socket, so a server that
    accepts and never answers, or answers with something else, is named in one line
    instead of leaving the Dask client waiting or reading a garbage length as a frame size.

    Raises
    ------
    UserError
        ``scheduler: ADDRESS ...``: malformed, unreachable, silent, or not a Dask scheduler.
    """
    addr = address if "://" in address else f"tcp://{address}"
    scheme, _, loc = addr.partition("://")
    if scheme not in ("tcp", "tls"):
        return addr  # other transports (inproc, ucx) are Dask's own to check
    host, sep, port_text = loc.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit():
        raise UserError(f"scheduler: cannot reach {addr}: expected {scheme}://HOST:PORT")
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, int(port_text)), timeout=min(timeout, 5.0))
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise UserError(f"scheduler: cannot reach {addr}: {reason}") from None
    if scheme == "tls":
        sock.close()  # the handshake is encrypted: the Dask client checks it
        return addr
    try:
        head = _read_exactly(sock, 8, deadline)
        if head is None:
            raise UserError(
                f"scheduler: {addr} accepted the connection but sent no Dask handshake within "
                f"{timeout:g} s (not a Dask scheduler, or it does not answer)"
            )
        (size,) = struct.unpack("<Q", head)
        body = _read_exactly(sock, size, deadline) if 0 < size <= _HANDSHAKE_MAX else None
        if body is None or b"pickle-protocol" not in body:
            shown = head.decode("ascii", "replace").strip() or head.hex()
            raise UserError(
                f"scheduler: {addr} is not a Dask scheduler (it answered {shown[:40]!r}, not "
                "a Dask handshake)"
            )
    except OSError as exc:
        raise UserError(f"scheduler: {addr} closed the connection ({_one_line(exc)})") from None
    finally:
        sock.close()
    return addr


def _read_exactly(sock: socket.socket, n: int, deadline: float) -> bytes | None:
    """``n`` bytes from ``sock`` before ``deadline`` (monotonic), None if they do not come."""
    buf = b""
    while len(buf) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        sock.settimeout(min(left, 0.5))  # short slices: a signal is handled between them
        try:
            chunk = sock.recv(n - len(buf))
        except TimeoutError:
            continue
        if not chunk:
            return None
        buf += chunk
    return buf


def connect_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT) -> Any:
    """A Dask client of the scheduler at ``address`` with at least one worker.

    Every wait is bounded by ``timeout`` s: the connection and handshake
    (:func:`probe_scheduler`), the client's connection, a worker joining.

    Raises
    ------
    UserError
        ``scheduler: ADDRESS ...`` naming what did not answer: a malformed address, a
        scheduler that cannot be reached, a server that is not a Dask scheduler, a scheduler
        without workers.
    """
    addr = probe_scheduler(address, timeout)
    from distributed import Client  # a dependency; imported here because it is slow to load

    try:
        client = Client(addr, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"scheduler: cannot connect to {addr}: {_one_line(exc)}") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        close_client(client, timeout)
        raise UserError(
            f"scheduler: {addr} has no workers (none joined within {timeout:g} s); start one "
            f"with 'dask worker {addr}'"
        ) from None
    except BaseException:
        close_client(client, 1.0)
        raise
    return client


def close_client(client: Any, timeout: float = 1.0) -> None:
    """Close a Dask client within about ``timeout`` s (its default waits up to 20 s)."""
    with contextlib.suppress(Exception):
        client.close(timeout=timeout)


def _run_dask(
    payload: WorkerPayload,
    tasks: list[ChunkTask],
    address: str,
    on_result: Callable[[ChunkTask, pd.DataFrame], None],
    timeout: float = SCHEDULER_TIMEOUT,
) -> None:
    from distributed import as_completed

    client = connect_scheduler(address, timeout)
    interrupted = False
    try:
        shared = client.scatter(payload, broadcast=True, hash=False, timeout=timeout)
        tag = uuid.uuid4().hex[:8]
        futures = {
            client.submit(_dask_evaluate, shared, t, key=f"montecarlo-{tag}-chunk-{t.index}"): t
            for t in tasks
        }
        idle_since: float | None = None
        looked = time.monotonic()
        ready = as_completed(list(futures), loop=client.loop)
        try:
            while futures:
                # polled: a signal is handled between polls, and the workers are counted
                done = ready.next_batch(block=False) if ready.has_ready() else []
                for fut in done:
                    task = futures.pop(fut)
                    try:
                        df = fut.result()
                    except Exception as exc:
                        raise RunFailed(_chunk_failure(task, exc)) from exc
                    on_result(task, df)
                    fut.release()
                if done:
                    continue
                time.sleep(_POLL)
                if time.monotonic() - looked >= 1.0:  # counting the workers asks the scheduler
                    looked = time.monotonic()
                    idle_since = _check_workers(client, address, timeout, idle_since)
        except BaseException:
            client.cancel(list(futures))
            raise
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        close_client(client, 1.0 if interrupted else timeout)


#: Seconds between two looks at the chunks running on a Dask scheduler.
_POLL = 0.2


def _check_workers(
    client: Any, address: str, timeout: float, idle_since: float | None
) -> float | None:
    """Raise RunFailed once the scheduler has had no worker for ``timeout`` s; returns
    since when it has had none (None: it has one)."""
    if client.scheduler_info().get("workers"):
        return None
    now = time.monotonic()
    if idle_since is None:
        return now
    if now - idle_since > timeout:
        raise RunFailed(
            f"scheduler: {address} has had no worker for {timeout:g} s; the finished chunks "
            "are kept: start a worker and run the same command with --resume"
        )
    return idle_since
