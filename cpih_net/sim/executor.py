"""Executors: where the runs of a sweep or a campaign execute, behind one interface.

A sweep or a campaign is a list of independent runs, each a pure function of its item (the
scenario, its parameters and its seed). An :class:`Executor` maps such a function over the items
and yields every result exactly once, in the order in which the runs finish; the callers put the
results back in item order (:meth:`Executor.map`), so the table or the campaign file they write
does not depend on where or in which order the runs executed.

* :class:`LocalExecutor`: a pool of worker processes on this machine (``spawn``), or this
  process alone for ``jobs=1``. The default.
* :class:`DaskExecutor`: the workers of an existing ``dask.distributed`` cluster
  (``pip install 'cpih-net[cluster]'``; Dask is imported only when this executor is made).
  Runs go out in chunks, with a bounded number of chunks in flight; a chunk whose worker died is
  rescheduled by Dask, and after Dask gives up on it (``KilledWorker``) resubmitted one run at a
  time, so that a single run that kills every worker it lands on ends as a :class:`RunFailure`
  and loses nothing else. Before the first run it checks that every worker runs the same
  cpih-net sources and numerical libraries as this machine (the results would differ otherwise).

A run that raises (any :class:`Exception`) gives a :class:`RunFailure` with the exception's type
and message, whichever process ran it: the caller records it like any other failure.

Examples
--------
>>> with LocalExecutor(jobs=1) as executor:
...     executor.map(abs, [-2, 3, -5])
[2, 3, 5]
>>> with LocalExecutor(jobs=1) as executor:
...     executor.map(int, ["7", "x"])[1]
RunFailure(error="ValueError: invalid literal for int() with base 10: 'x'")
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.metadata
import importlib.util
import itertools
import logging
import math
import multiprocessing
import os
import platform
import re
import time
import uuid
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

from cpih_net.errors import ExecutorError

__all__ = [
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "RunDeadline",
    "RunFailure",
    "add_arguments",
    "die_with_parent",
    "environment_fingerprint",
    "from_arguments",
    "keep_freed_memory",
    "run_chunk",
]

T = TypeVar("T")
R = TypeVar("R")

#: the most runs one Dask task carries when the chunk size is chosen automatically
MAX_AUTO_CHUNK = 32
#: how often a Dask run may be resubmitted after Dask gave up on it (``KilledWorker``)
MAX_RESUBMITS = 2
#: the packages whose sources every Dask worker must share with this machine
DEFAULT_PACKAGES = ("cpih_net",)
#: glibc ``mallopt`` parameters (``malloc.h``)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: arrays below this size come from the heap, and this much freed memory stays there
_KEEP_BYTES = 64 << 20


def keep_freed_memory() -> bool:
    """Let this process's allocator reuse freed memory instead of returning it at once.

    A run allocates and frees arrays of a few hundred kilobytes to a few megabytes every
    round; glibc's default gives each of them fresh pages from the kernel (``mmap``) and hands
    them back when freed, so a worker spends a large part of its time in page faults. With
    the threshold raised, such arrays come from the heap and freed memory is kept for the next
    round (at most :data:`_KEEP_BYTES` more per process). The local pool's worker processes
    call this at start-up. Nothing changes but where the memory comes from: the results are
    the same. Returns whether it took effect (``False`` off glibc).
    """
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _KEEP_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, 2 * _KEEP_BYTES))


#: Linux ``prctl`` option: the signal this process gets when its parent thread dies
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> bool:
    """Ask the kernel to kill this process (``SIGKILL``) when process ``parent`` ends.

    A pool's workers otherwise outlive a parent killed with ``SIGKILL`` (or by the out-of-memory
    killer) and finish every run already handed to them, holding the cores for nothing. If
    ``parent`` has already gone by the time this is set, the process exits at once. Returns
    whether it took effect (``False`` off Linux).
    """
    import signal

    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return False
    if prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent:  # the parent died before the request was in place
        os._exit(1)
    return True


def _start_worker(parent: int) -> None:
    """The local pool's worker initialiser."""
    keep_freed_memory()
    die_with_parent(parent)


@dataclass(frozen=True)
class RunFailure:
    """A run that raised instead of returning a result.

    Attributes
    ----------
    error : str
        ``"ExceptionType: message"``.
    """

    error: str


@dataclass(frozen=True)
class RunDeadline(RunFailure):
    """A run stopped because it used more than its budget of CPU seconds (``deadline``).

    A run that needs more may be stuck (in C code, where nothing else can stop it) or only
    slow: it is not judged, and a replay with a bigger budget can judge it.

    Attributes
    ----------
    seconds : float
        The budget it used up.
    """

    seconds: float = 0.0


def run_chunk(fn: Callable[[T], R], chunk: Sequence[tuple[int, T]]) -> list[tuple[int, R | RunFailure]]:
    """Run ``fn`` on every ``(index, item)`` of a chunk: the unit of work a worker receives.

    An item whose run raises gives a :class:`RunFailure`; the other items still run.

    Examples
    --------
    >>> run_chunk(float, [(0, "1.5"), (1, "one")])
    [(0, 1.5), (1, RunFailure(error="ValueError: could not convert string to float: 'one'"))]
    """
    out: list[tuple[int, R | RunFailure]] = []
    for index, item in chunk:
        try:
            out.append((index, fn(item)))
        except Exception as exc:  # the run's own failure: recorded, never a lost sweep
            out.append((index, RunFailure(f"{type(exc).__name__}: {exc}")))
    return out


def _chunks(items: Sequence[T], size: int) -> list[list[tuple[int, T]]]:
    indexed = list(enumerate(items))
    return [indexed[k:k + size] for k in range(0, len(indexed), size)]


class Executor(ABC):
    """Runs a function over items; the results come back as the runs finish.

    Use it as a context manager: leaving the block (normally, on an error or on Ctrl-C) cancels
    whatever is still outstanding and releases the workers.
    """

    #: a short description for messages ("local pool of 4 processes", "Dask at tcp://...")
    description: str = "executor"
    #: the CPU seconds each run may use (:class:`LocalExecutor`); ``None``: no limit
    deadline: float | None = None

    @abstractmethod
    def map_unordered(self, fn: Callable[[T], R],
                      items: Sequence[T]) -> Iterator[tuple[int, R | RunFailure]]:
        """Yield ``(index, result)`` for every item, once each, in order of completion.

        ``fn`` must be picklable (a module-level function or a :func:`functools.partial` of
        one) unless the executor runs in this process.
        """

    def map(self, fn: Callable[[T], R], items: Sequence[T], *,
            on_result: Callable[[int], None] | None = None) -> list[R | RunFailure]:
        """Every item's result, in item order; ``on_result(n)`` after each ``n`` new results."""
        missing = object()
        results: list[Any] = [missing] * len(items)
        for index, result in self.map_unordered(fn, items):
            if results[index] is missing:  # a run resubmitted after a lost worker counts once
                results[index] = result
                if on_result is not None:
                    on_result(1)
        if any(r is missing for r in results):  # pragma: no cover - an executor bug
            raise ExecutorError(f"{self.description} lost "
                                f"{sum(r is missing for r in results)} results")
        return results

    def close(self) -> None:  # noqa: B027 - most executors hold nothing to release
        """Release the workers (idempotent)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class LocalExecutor(Executor):
    """Worker processes on this machine (``spawn``); ``jobs=1`` runs in this process.

    The processes start with the first map that needs them and stay until :meth:`close` (or
    an interrupted map, which stops them); they die with this process, however it ends
    (:func:`die_with_parent`).

    With a ``deadline``, every run executes in a worker process (``jobs=1`` too) under a budget
    of CPU seconds (``RLIMIT_CPU``, set afresh before each run, in whole seconds): a run that
    uses it up, stuck in C code or only slow, is killed with its worker by the kernel
    (``SIGXCPU``) and gives a :class:`RunDeadline`; so is one still going after
    :data:`WALL_FACTOR` times the budget in wall-clock seconds (blocked without using the CPU).
    A fresh worker replaces it and the other runs go on. CPU seconds, not
    wall-clock ones, so that the load of the machine does not decide which runs are cut (the
    machine's speed still does: the budget should be generous). The other runs' results are the
    same with or without it.

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: every core).
    chunk_size : int
        Runs per task sent to a worker process.
    deadline : float, optional
        CPU seconds each run may use (``None``: no limit).
    """

    def __init__(self, jobs: int | None = None, *, chunk_size: int = 1,
                 deadline: float | None = None) -> None:
        if jobs is not None and jobs < 1:
            raise ExecutorError(f"jobs must be >= 1, got {jobs}")
        if chunk_size < 1:
            raise ExecutorError(f"chunk size must be >= 1, got {chunk_size}")
        if deadline is not None and not (deadline > 0 and math.isfinite(deadline)):
            raise ExecutorError(f"the run deadline must be > 0 CPU seconds, got {deadline}")
        self.jobs = jobs or os.cpu_count() or 1
        self.chunk_size = chunk_size
        self.deadline = deadline
        self.description = ("this process" if self.jobs == 1 and deadline is None
                            else f"local pool of {self.jobs} processes")
        self._pool: ProcessPoolExecutor | None = None
        self._pool_size = 0

    def _processes(self, needed: int) -> ProcessPoolExecutor:
        if self._pool is None or self._pool_size < needed:
            self.close()
            self._pool = ProcessPoolExecutor(max_workers=needed,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_start_worker,
                                             initargs=(os.getpid(),))
            self._pool_size = needed
        return self._pool

    def map_unordered(self, fn: Callable[[T], R],
                      items: Sequence[T]) -> Iterator[tuple[int, R | RunFailure]]:
        chunks = _chunks(items, self.chunk_size)
        if self.deadline is not None:
            yield from _supervised(fn, chunks, self.jobs, self.deadline)
            return
        if self.jobs == 1 or len(chunks) <= 1:
            for chunk in chunks:
                yield from run_chunk(fn, chunk)
            return
        pool = self._processes(min(self.jobs, len(chunks)))
        todo = iter(chunks)
        pending: set[Future[list[tuple[int, R | RunFailure]]]] = set()
        finished = False
        try:
            for chunk in itertools.islice(todo, 4 * self.jobs):
                pending.add(pool.submit(run_chunk, fn, chunk))
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    try:
                        results = future.result()
                    except BrokenProcessPool as exc:
                        raise ExecutorError("a worker process of the local pool died (killed, or "
                                            "out of memory) while running") from exc
                    yield from results
                    for chunk in itertools.islice(todo, 1):
                        pending.add(pool.submit(run_chunk, fn, chunk))
            finished = True
        finally:
            if not finished:  # Ctrl-C or an error: stop the processes and what they queued
                pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


#: A run with a deadline of ``D`` CPU seconds is also stopped after ``WALL_FACTOR * D``
#: wall-clock seconds: one blocked without using the CPU (asleep, deadlocked) never uses up
#: its CPU budget.
WALL_FACTOR = 10


def _cpu_seconds() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return float(usage.ru_utime + usage.ru_stime)


def _budget_worker(conn: Any, parent: int, deadline: float) -> None:
    """A supervised worker: ``(fn, chunk)`` in, one ``(index, result)`` out per run, each run
    under ``deadline`` CPU seconds (the kernel kills this process with ``SIGXCPU`` past it)."""
    import resource
    import signal

    _start_worker(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops us
    with contextlib.suppress(ValueError, OSError):  # no core file of a run killed for its time
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    hard = resource.getrlimit(resource.RLIMIT_CPU)[1]
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        fn, chunk = task
        for index, item in chunk:
            soft = math.ceil(_cpu_seconds() + deadline)
            if hard != resource.RLIM_INFINITY:
                soft = min(soft, hard)
            resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))
            conn.send(run_chunk(fn, [(index, item)])[0])


class _Worker:
    """One supervised worker process and the chunk it is running."""

    def __init__(self, deadline: float) -> None:
        context = multiprocessing.get_context("spawn")
        self.conn, theirs = context.Pipe()
        self.process = context.Process(target=_budget_worker,
                                       args=(theirs, os.getpid(), deadline), daemon=True)
        self.process.start()
        theirs.close()
        self.chunk: list[Any] = []
        self.done = 0
        #: when the run it is on started (``time.monotonic``); whether it was killed for idling
        self.since = 0.0
        self.idled = False

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=10)


def _supervised(fn: Callable[[T], R], chunks: list[list[tuple[int, T]]], jobs: int,
                deadline: float) -> Iterator[tuple[int, R | RunFailure]]:
    """:meth:`LocalExecutor.map_unordered` with a CPU budget per run: each worker runs one
    chunk at a time and reports each run as it ends, so that the run a dead worker was on is
    known; one killed for its time (``SIGXCPU``, or by this process after ``WALL_FACTOR``
    times the budget in wall-clock seconds) gives a :class:`RunDeadline`, is replaced and its
    worker's chunk goes on in a fresh one. A worker dead of anything else is an
    :class:`~cpih_net.errors.ExecutorError`, as in the pool without a deadline."""
    import signal
    from multiprocessing.connection import wait as wait_for

    queue: deque[list[tuple[int, T]]] = deque(chunks)
    workers: list[_Worker] = []
    wall = WALL_FACTOR * deadline
    try:
        workers = [_Worker(deadline) for _ in range(max(1, min(jobs, len(chunks))))]
        idle = list(workers)
        while queue or len(idle) < len(workers):
            while queue and idle:
                w = idle.pop()
                w.chunk, w.done, w.since = queue.popleft(), 0, time.monotonic()
                w.conn.send((fn, w.chunk))
            busy = [w for w in workers if w not in idle]
            now = time.monotonic()
            for w in busy:  # blocked without using the CPU (asleep, deadlocked): stopped too
                if now - w.since > wall and w.process.is_alive():
                    w.idled = True
                    w.process.kill()
            ready = set(wait_for([w.conn for w in busy] + [w.process.sentinel for w in busy],
                                 timeout=max(0.0, min(w.since for w in busy) + wall - now)))
            for w in busy:
                dead = w.process.sentinel in ready
                if w.conn in ready or dead:
                    try:
                        while w.conn.poll():  # every result sent before it died, too
                            yield w.conn.recv()
                            w.done += 1
                            w.since = time.monotonic()
                    except (EOFError, OSError):
                        dead = True
                if w.done == len(w.chunk) and not dead:
                    idle.append(w)
                    continue
                if not dead:
                    continue
                w.process.join(timeout=10)
                code = w.process.exitcode
                if w.done < len(w.chunk):  # (else it died just after its last run: none lost)
                    if code != -signal.SIGXCPU and not w.idled:
                        raise ExecutorError(f"a worker process of the local pool died (exit "
                                            f"{code}: killed, or out of memory) while running")
                    stuck, rest = w.chunk[w.done], w.chunk[w.done + 1:]
                    used = (f"more than {deadline:g} CPU seconds" if not w.idled else
                            f"{wall:g} wall-clock seconds ({WALL_FACTOR} times its budget of "
                            f"{deadline:g} CPU seconds) without ending")
                    yield stuck[0], RunDeadline(
                        f"deadline: the run used {used} (a bigger budget can judge it)",
                        deadline)
                    if rest:
                        queue.appendleft(rest)
                w.stop()
                fresh = _Worker(deadline)
                workers[workers.index(w)] = fresh
                idle.append(fresh)
    finally:
        for w in workers:
            with contextlib.suppress(OSError, BrokenPipeError):
                if w.process.is_alive():
                    w.conn.send(None)
            w.stop()


# --------------------------------------------------------------------------- Dask


_ADDRESS = re.compile(r"^(?:(?P<scheme>[a-z][a-z0-9+.-]*)://)?(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\s\[\]]+)"
                      r":(?P<port>\d{1,5})$")
_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_address(address: str) -> str:
    """A scheduler address ``[tcp://]HOST:PORT`` (also ``tls``, ``ws``, ``wss``, ``ucx``).

    Examples
    --------
    >>> check_address("10.0.0.5:8786"), check_address("tls://sched.lab:8786")
    ('tcp://10.0.0.5:8786', 'tls://sched.lab:8786')
    >>> check_address("tcp//sched")
    Traceback (most recent call last):
    ...
    cpih_net.errors.ExecutorError: --scheduler: expected [tcp://]HOST:PORT, got 'tcp//sched'
    """
    match = _ADDRESS.match(address.strip())
    if not match or not 0 < int(match["port"]) < 65536 or (
            match["scheme"] is not None and match["scheme"] not in _SCHEMES):
        raise ExecutorError(f"--scheduler: expected [tcp://]HOST:PORT, got {address!r}")
    return f"{match['scheme'] or 'tcp'}://{match['host']}:{match['port']}"


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ExecutorError("--scheduler needs Dask: pip install 'cpih-net[cluster]' "
                            f"({exc})") from None
    return distributed


def _source_digest(package: str) -> str:
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return "missing"
    root = Path(next(iter(spec.submodule_search_locations)))
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def environment_fingerprint(packages: Sequence[str] = DEFAULT_PACKAGES) -> dict[str, str]:
    """What a run's bits depend on besides its item: Python, numpy, scipy and our sources.

    Every Dask worker must give the same fingerprint as the client; ``packages`` are hashed
    file by file (their ``.py`` sources), so an edited checkout is told from the installed one.
    """
    out = {"python": platform.python_version(), "machine": platform.machine()}
    for dist in ("numpy", "scipy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "missing"
    for package in packages:
        out[f"{package} sources"] = _source_digest(package)
    return out


def _auto_chunk(runs: int, threads: int) -> int:
    return max(1, min(MAX_AUTO_CHUNK, runs // (4 * max(threads, 1))))


class DaskExecutor(Executor):
    """The workers of an existing ``dask.distributed`` cluster.

    Parameters
    ----------
    address : str
        The scheduler, ``[tcp://]HOST:PORT``.
    timeout : float
        Seconds to reach the scheduler and to wait for its first worker.
    chunk_size : int, optional
        Runs per task (default: chosen from the number of runs and of worker threads, at most
        :data:`MAX_AUTO_CHUNK`).
    packages : sequence of str
        Packages whose sources every worker must share with this machine (the callers' code).
    client : distributed.Client, optional
        Use this client instead of connecting (it is left open by :meth:`close`).
    quiet : bool
        Silence the ``distributed`` loggers of this process (the command line reports every
        failure in one line of its own; Dask would add tracebacks of its reconnection attempts).

    Raises
    ------
    ExecutorError
        Dask is not installed, the scheduler cannot be reached, it has no worker, or a worker
        cannot import cpih-net or runs different sources or library versions.
    """

    def __init__(self, address: str | None = None, *, timeout: float = 10.0,
                 chunk_size: int | None = None, packages: Sequence[str] = DEFAULT_PACKAGES,
                 client: Any = None, quiet: bool = False) -> None:
        if chunk_size is not None and chunk_size < 1:
            raise ExecutorError(f"chunk size must be >= 1, got {chunk_size}")
        if timeout <= 0:
            raise ExecutorError(f"scheduler timeout must be > 0, got {timeout}")
        if client is None:
            if address is None:
                raise ExecutorError("DaskExecutor needs a scheduler address or a client")
            address = check_address(address)
        self._distributed = _import_distributed()
        if quiet:
            for name in ["distributed", *logging.root.manager.loggerDict]:
                if name == "distributed" or name.startswith("distributed."):
                    logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        self.chunk_size = chunk_size
        self._owns_client = client is None
        if client is None:
            try:
                client = self._distributed.Client(address, timeout=timeout, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(f"cannot reach the Dask scheduler at {address} within "
                                    f"{timeout:g} s ({type(exc).__name__})") from None
        self._client = client
        self.address = str(client.scheduler.address)
        self.description = f"Dask cluster at {self.address}"
        try:
            self._check_workers(timeout, tuple(packages))
        except BaseException:
            self.close()
            raise

    def _check_workers(self, timeout: float, packages: tuple[str, ...]) -> None:
        try:
            self._client.wait_for_workers(1, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"the Dask scheduler at {self.address} has no worker (waited "
                                f"{timeout:g} s); start some: dask worker {self.address}") from exc
        here = environment_fingerprint(packages)
        try:
            there = self._client.run(environment_fingerprint, packages)
        except Exception as exc:
            raise ExecutorError(f"the Dask workers cannot run cpih-net ({type(exc).__name__}: "
                                f"{exc}); install it on every worker (docs/cluster.md)") from None
        for worker, theirs in sorted(there.items()):
            for key, value in here.items():
                if theirs.get(key) != value:
                    raise ExecutorError(
                        f"Dask worker {worker} has {key} {theirs.get(key)}, this machine "
                        f"{value}: the results would not be the same; install the same versions "
                        f"everywhere (docs/cluster.md)")

    def _threads(self) -> int:
        try:
            return int(sum(self._client.nthreads().values()))
        except (OSError, TimeoutError):
            return 1

    def map_unordered(self, fn: Callable[[T], R],
                      items: Sequence[T]) -> Iterator[tuple[int, R | RunFailure]]:
        distributed = self._distributed
        threads = self._threads()
        size = self.chunk_size or _auto_chunk(len(items), threads)
        queue: deque[tuple[list[tuple[int, T]], int]] = deque(
            (chunk, 0) for chunk in _chunks(items, size))
        running: dict[Any, tuple[list[tuple[int, T]], int]] = {}
        tag = uuid.uuid4().hex[:12]
        refreshed = time.monotonic()
        ac = distributed.as_completed(loop=self._client.loop)

        def top_up() -> None:
            nonlocal threads, refreshed
            if time.monotonic() - refreshed > 2.0:  # workers come and go
                threads, refreshed = self._threads(), time.monotonic()
            while queue and len(running) < max(4, 2 * threads):
                chunk, attempt = queue.popleft()
                future = self._client.submit(run_chunk, fn, chunk, pure=False,
                                             key=f"cpih-run-{tag}-{chunk[0][0]}-{attempt}")
                running[future] = (chunk, attempt)
                ac.add(future)

        try:
            top_up()
            for batch in ac.batches():
                finished = [f for f in batch if f.status == "finished"]
                if finished:
                    try:
                        gathered = self._client.gather(finished)
                    except Exception as exc:  # the scheduler went away, or a bad result
                        if self._client.status != "running":
                            raise ExecutorError(f"lost the Dask scheduler at {self.address} "
                                                f"({type(exc).__name__})") from None
                        raise ExecutorError(f"could not fetch results from the Dask cluster at "
                                            f"{self.address} ({type(exc).__name__}: {exc})") from None
                    for results in gathered:
                        yield from results
                for future in batch:
                    chunk, attempt = running.pop(future)
                    if future.status == "finished":
                        continue
                    if future.status == "error":
                        error = future.exception()
                        if not isinstance(error, distributed.KilledWorker):
                            raise ExecutorError(f"a Dask task failed outside its runs: "
                                                f"{type(error).__name__}: {error}")
                        if len(chunk) > 1:  # find the run that kills its workers, if any
                            queue.extendleft(([item], attempt + 1) for item in reversed(chunk))
                        elif attempt < MAX_RESUBMITS:
                            queue.appendleft((chunk, attempt + 1))
                        else:
                            yield chunk[0][0], RunFailure(
                                f"KilledWorker: every worker that ran this run died "
                                f"({attempt + 1} submissions; out of memory, or a crash?)")
                    elif future.status in ("pending", "lost"):  # being recomputed
                        running[future] = (chunk, attempt)
                        ac.add(future)
                    else:
                        raise ExecutorError(f"lost the Dask scheduler at {self.address} "
                                            f"(a task was {future.status})")
                top_up()
        finally:
            if running:  # Ctrl-C or an error: nothing keeps computing for nobody
                with contextlib.suppress(Exception):  # the scheduler may be gone already
                    self._client.cancel(list(running), reason="cpih: cancelled by the client")
                running.clear()

    def close(self) -> None:
        if self._owns_client and self._client is not None:
            with contextlib.suppress(Exception):  # closing a client whose scheduler is gone
                self._client.close(timeout=5)
        self._client = None


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The execution options shared by ``cpih sweep`` and ``cpih campaign``."""
    group = parser.add_argument_group("execution")
    group.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="run on this dask.distributed cluster instead of local processes "
                            "(needs pip install 'cpih-net[cluster]')")
    group.add_argument("--scheduler-timeout", type=float, default=10.0, metavar="SECONDS",
                       help="seconds to reach the scheduler and its first worker (default 10)")
    group.add_argument("--chunk", type=int, default=None, metavar="N",
                       help="runs per task sent to a worker (default: 1 locally, chosen from "
                            "the cluster's size with --scheduler)")


def from_arguments(args: argparse.Namespace, jobs: int | None,
                   packages: Sequence[str] = DEFAULT_PACKAGES,
                   deadline: float | None = None) -> Executor:
    """The executor that the parsed options ask for (Dask is imported only with --scheduler);
    ``deadline``: the CPU seconds each run of the local pool may use (not on Dask)."""
    if args.chunk is not None and args.chunk < 1:
        raise ExecutorError(f"--chunk: must be >= 1, got {args.chunk}")
    if args.scheduler is None:
        return LocalExecutor(jobs, chunk_size=args.chunk or 1, deadline=deadline)
    if jobs is not None:
        raise ExecutorError("--jobs and --scheduler exclude each other (the cluster's workers "
                            "decide the parallelism)")
    if not args.scheduler_timeout > 0:
        raise ExecutorError(f"--scheduler-timeout: must be > 0, got {args.scheduler_timeout}")
    return DaskExecutor(args.scheduler, timeout=args.scheduler_timeout, chunk_size=args.chunk,
                        packages=packages, quiet=True)
