"""The Dask cluster of ``vprfuse sweep`` (:mod:`vprfuse.app.sweep`): a client on a running scheduler or on an
embedded :class:`distributed.LocalCluster`, the scheduler address checked before any work, the workers' setup
(signals, locks) and a failed task's one-line reason."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator
from typing import Any

from tqdm import tqdm

from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fileio import INTERRUPT_SIGNALS

__all__ = ["ALLOWED_FAILURES", "INSTALL_HINT", "MAX_WORKERS_PER_CORE", "check_scheduler", "dask_client", "dask_setup"]

#: Worker deaths a task may cause before the embedded cluster's scheduler gives up on it (Dask's default).
ALLOWED_FAILURES = 3
#: How to get the engine.
INSTALL_HINT = "vprfuse sweep needs Dask: pip install 'vprfuse[sweep]' (that is, dask and distributed)"
#: The embedded cluster's processes per usable core at most: the pairs are CPU-bound, and every process holds the
#: libraries (hundreds of MB), so far more processes than cores only exhaust memory.
MAX_WORKERS_PER_CORE = 4


def one_line(exc: BaseException) -> str:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return (
            "the workers running this pair died repeatedly (a crash in native code, or memory beyond a worker's "
            "limit); Dask's allowed-failures retries are spent"
        )
    msg = " ".join(str(exc).split()) or "(no message)"
    return msg if isinstance(exc, VprfuseError) else f"internal error ({type(exc).__name__}: {msg})"


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None, allowed_failures: int) -> Iterator[Any]:
    """A Dask client on the given scheduler, or on an embedded LocalCluster of ``workers`` processes."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    if scheduler:
        if workers is not None:
            raise ConfigError("--workers sizes the embedded cluster; a running scheduler (--scheduler) has its own")
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({' '.join(str(exc).split())})") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                raise ConfigError(
                    f"--scheduler {scheduler}: no workers; start some with 'dask worker {scheduler}'"
                ) from None
            with _quiet_on_interrupt():
                yield client
        return
    cores = len(os.sched_getaffinity(0))
    n = workers if workers is not None else cores
    if not 1 <= n <= MAX_WORKERS_PER_CORE * cores:
        raise ConfigError(
            f"--workers must be from 1 to {MAX_WORKERS_PER_CORE * cores} ({MAX_WORKERS_PER_CORE} per core of the "
            f"{cores} this process may use; each worker is a process of its own), got {n}"
        )
    settings = {
        "distributed.scheduler.allowed-failures": int(allowed_failures),
        "distributed.scheduler.worker-saturation": 1.0,  # one task per worker: a death takes only its own task
        # less background polling: these tasks take seconds, not milliseconds
        "distributed.admin.tick.interval": "1s",
        "distributed.worker.memory.monitor-interval": "1s",
        "distributed.admin.system-monitor.interval": "2s",
    }
    # multiprocessing's resource tracker, the process that frees the workers' semaphores, ignores SIGINT and SIGTERM
    # but dies of SIGHUP and then prints tracebacks; started with SIGHUP blocked, it outlives a hang-up too
    if hasattr(signal, "SIGHUP") and hasattr(signal, "pthread_sigmask"):
        from multiprocessing import resource_tracker

        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
        try:
            resource_tracker.ensure_running()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            # the scheduler's HTTP server (metrics, even without a dashboard) takes any free port: the default, 8787,
            # is often a notebook's own cluster, and taking it warns
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.CRITICAL,
            preload=[__name__],  # dask_setup below, in every worker process (restarted ones too)
        )
    with cluster, Client(cluster) as client:
        with _quiet_on_interrupt():
            yield client


def check_scheduler(address: str) -> str:
    """``address`` if it is a Dask scheduler address (``tcp://host:port``, ``host:port``, ``tls://``, ``ws://``,
    ...) with a host and a port from 1 to 65535; else a :class:`~vprfuse.errors.ConfigError` in one line.

    Parsed by Dask's own functions, before the sweep locks its folder or starts anything.
    """
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
        from distributed.comm.registry import backends
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    want = "expected a Dask scheduler address such as tcp://host:8786"
    try:
        scheme, loc = parse_address(str(address))
    except ValueError as exc:
        raise ConfigError(f"--scheduler {address!r}: {exc}; {want}") from None
    if scheme not in backends:
        raise ConfigError(f"--scheduler {address!r}: unknown protocol {scheme!r} (Dask knows {', '.join(backends)})")
    if scheme in ("inproc", "ucx"):
        return str(address)
    try:
        host, port = parse_host_port(loc)
    except ValueError as exc:
        raise ConfigError(f"--scheduler {address!r}: {exc}; {want}") from None
    if not host or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ConfigError(f"--scheduler {address!r}: host and a port from 1 to 65535 needed; {want}")
    return str(address)


@contextlib.contextmanager
def _quiet_on_interrupt() -> Iterator[None]:
    """On an interrupt, silence Dask's logging in this process before the client and cluster close.

    Closing them with tasks in flight logs a ``CommClosedError`` traceback per open connection (dozens on a large
    sweep) that would bury the one line the command line prints; the interrupt is reported there instead.
    """
    try:
        yield
    except KeyboardInterrupt:
        for name in ("distributed", "tornado", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise


def dask_setup(worker: Any) -> None:
    """Worker preload of the embedded cluster: a worker process ignores the interrupt signals and creates no
    semaphore of its own.

    The signals reach a whole process group (Ctrl-C, a closed terminal, ``kill -- -PGID``, a batch system's cancel);
    its nanny, in the sweep's process, stops it when that process handles the signal. Without this every worker
    would also die on the signal itself and print a traceback of its own.

    tqdm's first bar in a process creates a ``multiprocessing.RLock``, a named semaphore registered with the resource
    tracker the whole cluster shares; a worker that its nanny kills on shutdown (it does when the worker is slow to
    stop, as on a loaded machine) never unregisters it, and the tracker then warns of a leaked semaphore. A worker's
    bars need no lock across processes, so a thread lock is given to tqdm before any bar exists.
    """
    tqdm.set_lock(threading.RLock())
    if threading.current_thread() is threading.main_thread():
        for signum in INTERRUPT_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
