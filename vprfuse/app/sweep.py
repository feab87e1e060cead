"""``vprfuse sweep``: every (reference, query) pair of a manifest x policies x modes, as tasks on a Dask cluster.

An embedded :class:`distributed.LocalCluster` (one single-threaded worker process per core) runs the sweep unless
a running scheduler's address is given; docs/scaling.md shows how to run one across machines.

What travels
    Tasks carry paths and settings, never arrays. An *input* task hashes one distinct input (a bag is extracted
    once, whatever the number of pairs it is in, into ``DIR/traverses/<name>-<key>.npz``, keyed by its content and
    the extraction settings); a *pair* task reads its two traverses and monitor files on its worker, runs
    :func:`vprfuse.fusion.compare_pair` and writes ``DIR/pairs/<name>/`` itself, returning only its table rows.
    Every path must therefore be readable under the same name on every worker (a shared filesystem). A pair task
    matches with as many threads as its worker has (one in the embedded cluster), so pairs run side by side.

Memory per task
    An input task holds one traverse's descriptors (frames x dimension x 4 bytes: 36,000 frames of 756-d HOG,
    1 h at 10 Hz, are 109 MB) plus one batch of decoded images. A pair task holds both traverses, the match
    features (frames x 241 float64, 70 MB for that hour), at most ``max_elements`` = 2**24 distance-matrix
    elements of one chunk (:func:`vprfuse.integrity.matching.match`) and the policies' trajectories; the
    figures are drawn one at a time.

Faults
    A task that raises gives its pair ``status = error`` rows with the one-line message. A worker that dies is
    restarted and its task retried by Dask; a pair whose task has killed ``allowed_failures + 1`` workers
    (Dask's ``KilledWorker``) is marked as error. The embedded cluster gives each worker one task at a time
    (``worker-saturation`` 1.0), so a dying worker takes only its own pair's attempt with it.

Resume
    ``DIR/pairs/<name>/result.json`` records the pair's rows and a key: SHA-256 of the inputs' and monitors'
    contents, the extraction settings, tolerance, policies, modes, the localizers' settings the manifest gives
    (where it gives any) and the vprfuse version. With ``resume`` a pair whose record has the same key is not
    recomputed.

Records
    Each pair's ``run.json`` and ``sweep.json`` hold the full settings the localizers ran with (``localizer``, as
    ``vprfuse compare``'s ``run.json``); ``sweep.json`` has the top-level ones, and a pair's own under its entry in
    ``pairs`` where its ``[pairs.localizer]`` changes them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse import __version__
from vprfuse.app.inputs import content_digest, load_monitors, read_bag
from vprfuse.app.manifest import InputSpec, PairSpec, SweepManifest, load_manifest, localizer_config
from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fileio import (
    INTERRUPT_SIGNALS,
    LOCK,
    atomic_dir,
    atomic_file,
    folder_lock,
    foreign_files,
    is_output_dir,
    marker_info,
    not_output_reason,
    write_marker,
)
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, markdown_table

__all__ = ["ALLOWED_FAILURES", "INSTALL_HINT", "SWEEP_COLUMNS", "Prepared", "prepare_input", "run_pair", "sweep"]

#: The columns of ``results.csv``, one row per pair x policy x mode.
SWEEP_COLUMNS: tuple[str, ...] = (
    "pair",
    "reference",
    "query",
    "policy",
    "mode",
    *METRIC_COLUMNS,
    "gate_accepted_share",
    "wall_s",
    "status",
    "error",
)
#: Worker deaths a task may cause before the embedded cluster's scheduler gives up on it (Dask's default).
ALLOWED_FAILURES = 3
#: How to get the engine.
INSTALL_HINT = "vprfuse sweep needs Dask: pip install 'vprfuse[sweep]' (that is, dask and distributed)"

_RECORD = "result.json"  # per pair
#: The embedded cluster's processes per usable core at most: the pairs are CPU-bound, and every process holds the
#: libraries (hundreds of MB), so far more processes than cores only exhaust memory.
MAX_WORKERS_PER_CORE = 4
_RUN_RECORD = "sweep.json"  # per sweep folder (the folder itself is marked by vprfuse.fileio.MARKER)
_NUMERIC = (*METRIC_COLUMNS, "gate_accepted_share", "wall_s")


@dataclass(frozen=True)
class Prepared:
    """An input ready for pair tasks: the traverse file to read and the key of its content and settings."""

    path: str
    key: str
    source: str
    seconds: float
    cached: bool


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


# ---------------------------------------------------------------------------------------------------------------
# tasks (run on the workers)
def prepare_input(spec: InputSpec, cache_dir: str) -> Prepared:
    """Task: hash one input; a bag is extracted into ``cache_dir`` unless a traverse of the same key is there."""
    t0 = time.perf_counter()
    key = _digest({"content": content_digest(spec.path), "settings": spec.settings})
    if not spec.is_bag:
        return Prepared(spec.path, key, spec.path, time.perf_counter() - t0, cached=False)
    out = Path(cache_dir) / f"{_safe(Path(spec.path).stem)}-{key[:16]}.npz"
    cached = out.exists() and _loads(out)
    if not cached:  # a damaged cache entry (a disk error, a copy cut short) is rebuilt, not failed on every rerun
        assert spec.settings is not None  # a bag input carries its extraction settings
        read_bag(spec.path, spec.settings).save(out)  # atomic: a killed task leaves no partial file
    return Prepared(str(out), key, spec.path, time.perf_counter() - t0, cached)


def _loads(path: Path) -> bool:
    """Whether the cached traverse ``path`` reads back whole."""
    from vprfuse.datasets.traverse import Traverse
    from vprfuse.errors import DataError

    try:
        Traverse.load(path).validate()
    except DataError:
        return False
    return True


def _pair_key(
    pair: PairSpec,
    ref: Prepared,
    qry: Prepared,
    policies: Sequence[str],
    modes: Sequence[str],
    odometry_bias: bool | None,
    standardise: bool,
) -> str:
    monitors = {"monitor": pair.monitor, **pair.baselines}
    settings = {
        "version": __version__,
        "reference": ref.key,
        "query": qry.key,
        "monitors": {k: content_digest(v) for k, v in monitors.items()},
        "tolerance_m": pair.tolerance_m,
        "policies": list(policies),
        "modes": list(modes),
    }
    # only where set, so that an earlier sweep without them is still resumed
    if odometry_bias is not None:
        settings["odometry_bias"] = odometry_bias
    if standardise:
        settings["standardise_candidates"] = True
    if pair.localizer:
        settings["localizer"] = pair.localizer
    return _digest(settings)


def _load(prep: Prepared):
    from vprfuse.datasets.bags.motion import check_traverse_motion
    from vprfuse.datasets.traverse import Traverse

    tr = Traverse.load(prep.path)
    tr.metadata["source"] = prep.source  # name the bag, not the cache file
    if not prep.cached and prep.path == prep.source:  # a traverse file given as it is: its odometry unchecked yet
        check_traverse_motion(tr)
    return tr


def _read_record(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / _RECORD).read_text())
    except (OSError, ValueError):
        return None


def run_pair(
    pair: PairSpec,
    reference: Prepared,
    query: Prepared,
    policies: Sequence[str],
    modes: Sequence[str],
    pairs_dir: str,
    resume: bool,
    odometry_bias: bool | None = None,
    standardise: bool = False,
) -> dict[str, Any]:
    """Task: one pair's comparison in every mode, written to ``pairs_dir/<name>/``; returns its rows.

    ``odometry_bias`` and ``standardise``: the manifest's ``odometry_bias`` and ``standardise_candidates``; the
    other settings of the localizers are the pair's own (:attr:`PairSpec.localizer`).

    Returns
    -------
    dict
        ``rows`` (``{column: value}`` in policy x mode order, :data:`SWEEP_COLUMNS`), ``resumed`` (the record of an
        earlier run with the same key was reused), ``seconds`` (time in this task) and, when computed, its
        ``compute_s`` (reading, matching, localizing) and ``write_s`` (outputs and figures), and ``gate_warnings``
        (a line per monitor that accepted almost none of the query's matches,
        :func:`~vprfuse.integrity.gate_report.empty_gate_lines`).
    """
    from vprfuse.app.outputs import write_comparison, write_json
    from vprfuse.fusion.evaluation.compare import compare_pair

    t0 = time.perf_counter()
    folder = Path(pairs_dir) / pair.name
    key = _pair_key(pair, reference, query, policies, modes, odometry_bias, standardise)
    if resume:
        rec = _read_record(folder)
        if rec is not None and rec.get("key") == key and isinstance(rec.get("rows"), list):
            rows = [  # JSON wrote NaN as null (an older record may lack a column); the labels are this manifest's
                _row(pair, r["policy"], r["mode"]) | {k: _number_or_nan(r.get(k)) for k in _NUMERIC}
                for r in rec["rows"]
            ]
            return {"rows": rows, "resumed": True, "seconds": time.perf_counter() - t0}
    monitors = load_monitors(pair.monitor, pair.baselines)
    threads = _worker_threads()  # one core per task: the cluster runs pairs side by side
    config = localizer_config(pair.localizer, odometry_bias)
    if pair.matches:
        from vprfuse.app.inputs import read_log
        from vprfuse.fusion.evaluation.compare import compare_log

        log = read_log(reference.path, tolerance_m=pair.tolerance_m)
        comps = compare_log(log, monitors, policies, modes, config=config)
    else:
        comps = compare_pair(
            _load(reference),
            _load(query),
            monitors,
            pair.tolerance_m,
            policies,
            modes,
            workers=threads,
            standardise=standardise,
            config=config,
        )
    t_compute = time.perf_counter() - t0
    from vprfuse.integrity.gate_report import empty_gate_lines

    first = next(iter(comps.values()))  # every mode shares the observations
    warnings = empty_gate_lines(first.obs.metadata.get("gates", {}))
    rows = []
    for mode, comp in comps.items():
        for policy, metrics in comp.table().items():
            rows.append(_row(pair, policy, mode) | {k: float(metrics.get(k, math.nan)) for k in _NUMERIC})
    with atomic_dir(folder, replace=True) as tmp:
        for mode, comp in comps.items():
            extra = {
                "policies": list(policies),
                "mode": mode,
                "odometry_bias": config.graph.odometry_bias,
                "standardise_candidates": standardise,
            }
            write_comparison(tmp / mode, comp, extra=extra, localizer=config)
        write_json(tmp / _RECORD, {"pair": pair.name, "key": key, "version": __version__, "rows": rows})
    seconds = time.perf_counter() - t0
    out = {"rows": rows, "resumed": False, "seconds": seconds, "compute_s": t_compute, "write_s": seconds - t_compute}
    return out | {"gate_warnings": warnings}


def _worker_threads() -> int | None:
    """Threads of the Dask worker running this task (None outside a worker)."""
    try:
        from distributed import get_worker

        return int(get_worker().state.nthreads)
    except (ImportError, ValueError, AttributeError):
        return None


def _number_or_nan(value: Any) -> float:
    return math.nan if value is None else float(value)


def _row(pair: PairSpec, policy: str, mode: str, error: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {"pair": pair.name, "reference": pair.reference.label, "query": pair.query.label}
    row |= {"policy": policy, "mode": mode} | {k: math.nan for k in _NUMERIC}
    return row | {"status": "error" if error else "ok", "error": error}


def _one_line(exc: BaseException) -> str:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return (
            "the workers running this pair died repeatedly (a crash in native code, or memory beyond a worker's "
            "limit); Dask's allowed-failures retries are spent"
        )
    msg = " ".join(str(exc).split()) or "(no message)"
    return msg if isinstance(exc, VprfuseError) else f"internal error ({type(exc).__name__}: {msg})"


# ---------------------------------------------------------------------------------------------------------------
# the client
@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None, allowed_failures: int) -> Iterator[Any]:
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


def _announce(m: SweepManifest, progress: bool) -> None:
    """Say the sweep's size before it starts: a grid of 100,000 runs should not be a surprise an hour later."""
    n = len(m.pairs) * len(m.policies) * len(m.modes)
    if progress:
        print(
            f"sweep: {len(m.pairs)} pair(s) x {len(m.policies)} policies x {len(m.modes)} mode(s) = {n} run(s)",
            flush=True,
        )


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


def _check_out(out: Path, resume: bool, force: bool) -> None:
    """A new or empty folder, or an earlier sweep's with ``resume`` / ``force``; never someone else's folder."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out}: --out exists and is not a folder")
    if not any(e.name != LOCK for e in out.iterdir()):
        return
    if not (is_output_dir(out) or _earlier_sweep_record(out)):
        why = not_output_reason(out)
        raise ConfigError(f"{out}: --out is a folder vprfuse sweep did not write ({why}); choose another --out")
    wrote = marker_info(out).get("subcommand")
    if wrote not in (None, "sweep"):
        raise ConfigError(f"{out}: --out was written by 'vprfuse {wrote}', not by a sweep; choose another --out")
    if not (resume or force):
        raise ConfigError(f"{out}: holds an earlier sweep; pass --resume to continue it or --force to redo it")
    foreign = foreign_files(out) or []
    if foreign:  # a pair folder redone, or the cache, would take them with it
        listed = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        raise ConfigError(
            f"{out}: holds {len(foreign)} file(s) the sweep did not write ({listed}); move them out first"
        )


def _earlier_sweep_record(out: Path) -> bool:
    """A ``sweep.json`` as a sweep of this release wrote it before sweep folders carried
    :data:`vprfuse.fileio.MARKER`."""
    try:
        rec = json.loads((out / _RUN_RECORD).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(rec, dict) and {"manifest", "version", "policies", "modes", "status"} <= set(rec)


def _remove_leftovers(out: Path) -> None:
    """Temporary files and folders of an earlier sweep's killed tasks (their names say that vprfuse wrote them)."""
    leftovers = [*out.glob(".*.vprfuse-*.tmp"), *(out / "pairs").glob(".*.vprfuse-*.tmp")]
    for tmp in [*leftovers, *(out / "traverses").glob(".*.npz.*.tmp")]:
        if tmp.is_dir():
            shutil.rmtree(tmp)
        else:
            tmp.unlink()


def sweep(
    manifest: str | os.PathLike[str] | SweepManifest,
    out_dir: str | os.PathLike[str],
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    allowed_failures: int = ALLOWED_FAILURES,
    pair_task: Callable[..., dict[str, Any]] = run_pair,
) -> list[dict[str, Any]]:
    """Run every pair of a manifest with every policy in every mode on Dask; write the sweep folder.

    Parameters
    ----------
    manifest : path-like or SweepManifest
        The TOML manifest (:mod:`vprfuse.app.manifest`), checked entirely before any work.
    out_dir : path-like
        ``results.csv``, ``summary.md``, ``heatmap.png``, ``sweep.json``, ``pairs/<name>/<mode>/`` (what
        ``vprfuse compare`` writes) and ``traverses/`` (the extraction cache).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); default an embedded LocalCluster.
    workers : int, optional
        Worker processes of the embedded cluster (default: one per available core).
    resume : bool
        Keep the pairs of an earlier run in ``out_dir`` whose inputs and settings are unchanged.
    force : bool
        Recompute every pair of an earlier run in ``out_dir`` (its extraction cache is still used).
    allowed_failures : int
        Embedded cluster: worker deaths a pair may cause before it is marked as error.
    pair_task : callable
        The per-pair task, :func:`run_pair` (tests put faults in through it).

    Returns
    -------
    list of dict
        The rows of ``results.csv`` (:data:`SWEEP_COLUMNS`), pairs in manifest order, then policies, then modes;
        metrics are NaN in the rows of a failed pair (``status == "error"``, ``error`` says why).

    Raises
    ------
    ConfigError
        A bad manifest or output folder, Dask missing, or a scheduler that cannot be reached.
    """
    m = manifest if isinstance(manifest, SweepManifest) else load_manifest(manifest)
    out = Path(out_dir)
    if scheduler:
        check_scheduler(scheduler)
    if os.path.lexists(out) and not out.is_dir():
        raise ConfigError(f"{out}: --out exists and is not a folder")
    _announce(m, progress)
    created = not os.path.lexists(out)
    try:
        with folder_lock(out):  # the sweep writes in place: a second one into the same folder is refused
            _check_out(out, resume, force)
            return _sweep(m, out, scheduler, workers, resume, force, progress, allowed_failures, pair_task)
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # refused before any work: the folder it made for its lock goes too


def _sweep(
    m: SweepManifest,
    out: Path,
    scheduler: str | None,
    workers: int | None,
    resume: bool,
    force: bool,
    progress: bool,
    allowed_failures: int,
    pair_task: Callable[..., dict[str, Any]],
) -> list[dict[str, Any]]:
    """:func:`sweep` in its locked and checked folder."""
    if (out / _RUN_RECORD).exists():
        _remove_leftovers(out)
    t_start = time.perf_counter()
    cache, pairs_dir = out / "traverses", out / "pairs"
    try:
        with _client(scheduler, workers, allowed_failures) as client:
            t_cluster = time.perf_counter() - t_start
            out.mkdir(parents=True, exist_ok=True)
            if not is_output_dir(out):
                write_marker(out, subcommand="sweep")
            cache.mkdir(parents=True, exist_ok=True)
            pairs_dir.mkdir(exist_ok=True)
            _write_run_record(out, m, {"status": "running"})
            run_id = uuid.uuid4().hex[:8]
            inputs: dict[tuple[str, str], Any] = {}
            for pair in m.pairs:
                for spec in (pair.reference, pair.query):
                    ident = (spec.path, _digest(spec.settings))
                    if ident not in inputs:
                        key = f"vprfuse-input-{_safe(Path(spec.path).name)}-{len(inputs)}-{run_id}"
                        inputs[ident] = client.submit(prepare_input, spec, str(cache), key=key, pure=False)
            futures = {}
            for i, pair in enumerate(m.pairs):
                ref = inputs[(pair.reference.path, _digest(pair.reference.settings))]
                qry = inputs[(pair.query.path, _digest(pair.query.settings))]
                futures[pair.name] = client.submit(
                    pair_task,
                    pair,
                    ref,
                    qry,
                    m.policies,
                    m.modes,
                    str(pairs_dir),
                    resume,
                    m.odometry_bias,
                    m.standardise_candidates,
                    key=f"vprfuse-pair-{pair.name}-{i}-{run_id}",
                    pure=False,
                )
            outcomes = _gather(client, futures, progress)
            for name, o in outcomes.items():  # an earlier run's folder of a pair that failed now would contradict it
                if o["status"] == "error" and (pairs_dir / name / _RECORD).exists():
                    shutil.rmtree(pairs_dir / name)
            prepared = {}
            for (path, _), fut in inputs.items():
                with contextlib.suppress(Exception):  # a failed input is reported through its pairs
                    p = fut.result()
                    prepared[path] = {"seconds": p.seconds, "cached": p.cached, "traverse": p.path}
            n_workers = len(client.nthreads())
    except KeyboardInterrupt:
        # the cluster is closed by now (its workers with it): what their killed tasks left is removed
        if out.is_dir():
            _remove_leftovers(out)
        raise
    rows = [r for pair in m.pairs for r in _pair_rows(pair, m, outcomes[pair.name])]
    _write_outputs(out, m, rows)
    _write_run_record(
        out,
        m,
        {
            "status": "done",
            "scheduler": scheduler or "embedded LocalCluster",
            "workers": n_workers,
            "cluster_start_s": t_cluster,
            "wall_s": time.perf_counter() - t_start,
            "inputs": prepared,
            "pairs": {
                pair.name: {k: outcomes[pair.name].get(k) for k in _OUTCOME_KEYS} | _own_settings(pair, m)
                for pair in m.pairs
            },
        },
    )
    write_marker(out, files=True, subcommand="sweep")  # what is here now is the sweep's; anything added later is not
    return rows


def _gather(client: Any, futures: Mapping[str, Any], progress: bool) -> dict[str, dict[str, Any]]:
    """Each pair's outcome as its task finishes, with a progress bar over pairs; errors become outcomes too."""
    from distributed import as_completed

    names = {fut.key: name for name, fut in futures.items()}
    outcomes: dict[str, dict[str, Any]] = {}
    failed = 0
    with tqdm(total=len(futures), desc="pairs", unit="pair", disable=not progress) as bar:
        for fut in as_completed(list(futures.values())):
            name = names[fut.key]
            try:
                res = fut.result()
                outcomes[name] = {"status": "ok", **res}
                for line in res.get("gate_warnings", ()):
                    tqdm.write(f"vprfuse: warning: pair {name}: {line}", file=sys.stderr)
            except Exception as exc:  # the pair's rows say what happened; the other pairs go on
                failed += 1
                outcomes[name] = {"status": "error", "error": _one_line(exc), "resumed": False, "seconds": None}
            fut.release()
            bar.set_postfix(failed=failed)
            bar.update()
    return outcomes


def _pair_rows(pair: PairSpec, m: SweepManifest, outcome: Mapping[str, Any]) -> list[dict[str, Any]]:
    if outcome["status"] == "ok":
        by = {(r["policy"], r["mode"]): r for r in outcome["rows"]}
        return [by[(p, mode)] for p in m.policies for mode in m.modes]
    return [_row(pair, p, mode, outcome["error"]) for p in m.policies for mode in m.modes]


# ---------------------------------------------------------------------------------------------------------------
# outputs (client)
_OUTCOME_KEYS = ("status", "resumed", "seconds", "compute_s", "write_s", "error")


def _own_settings(pair: PairSpec, m: SweepManifest) -> dict[str, Any]:
    """``{"localizer": ...}``, the full settings of a pair whose ``[pairs.localizer]`` changes the top-level ones."""
    from vprfuse.fusion.core.settings import config_to_dict

    if pair.localizer == m.localizer:
        return {}
    return {"localizer": config_to_dict(localizer_config(pair.localizer, m.odometry_bias))}


def _write_run_record(out: Path, m: SweepManifest, info: Mapping[str, Any]) -> None:
    from vprfuse.app.outputs import write_json
    from vprfuse.fusion.core.settings import config_to_dict

    write_json(
        out / _RUN_RECORD,
        {
            "manifest": str(m.path),
            "version": __version__,
            "policies": m.policies,
            "modes": m.modes,
            "odometry_bias": m.odometry_bias,
            "standardise_candidates": m.standardise_candidates,
            "localizer": config_to_dict(localizer_config(m.localizer, m.odometry_bias)),
            **info,
        },
    )


def _write_outputs(out: Path, m: SweepManifest, rows: list[dict[str, Any]]) -> None:
    """``results.csv``, ``summary.md`` and ``heatmap.png``, each written whole or not at all."""
    from vprfuse.app import plots
    from vprfuse.app.outputs import write_csv

    write_csv(out / "results.csv", {c: [r[c] for r in rows] for c in SWEEP_COLUMNS})
    names = [p.name for p in m.pairs]
    value = {(r["pair"], r["policy"], r["mode"]): r["along_track_mean_m"] for r in rows}
    mean = {mode: np.array([[value[(pair, p, mode)] for pair in names] for p in m.policies]) for mode in m.modes}
    failed = {r["pair"] for r in rows if r["status"] == "error"}
    labels = [f"{n} (failed)" if n in failed else n for n in names]
    plots.plot_heatmap(out / "heatmap.png", mean, list(m.policies), labels)
    with atomic_file(out / "summary.md") as tmp:
        tmp.write_text(_summary(m, rows, mean))


def _summary(m: SweepManifest, rows: list[dict[str, Any]], mean: Mapping[str, np.ndarray]) -> str:
    failed = {r["pair"]: r["error"] for r in rows if r["status"] == "error"}
    names = [p.name for p in m.pairs]
    ok = [n for n in names if n not in failed]
    lines = [
        "# vprfuse sweep",
        "",
        f"Manifest `{m.path}`: {len(names)} pairs ({len(ok)} ok, {len(failed)} failed), "
        f"policies {', '.join(m.policies)}; modes {', '.join(m.modes)}. Per-row metrics: `results.csv`; "
        "per-pair outputs: `pairs/<name>/<mode>/`; heat map: `heatmap.png`.",
    ]
    for mode, a in mean.items():
        table = {}
        for j, n in enumerate(names):
            col = a[:, j]
            best = m.policies[int(np.nanargmin(col))] if np.isfinite(col).any() else "–"
            table[n] = {p: col[i] for i, p in enumerate(m.policies)} | {"best": best}
        lines += [
            "",
            f"## Mean along-track error (m), {mode}",
            "",
            markdown_table(table, [*m.policies, "best"], "pair"),
        ]
        if ok:
            ok_cols = a[:, [names.index(n) for n in ok]]
            agg = {
                p: {
                    "median over pairs": _nan_stat(np.nanmedian, ok_cols[i]),
                    "worst pair": _nan_stat(np.nanmax, ok_cols[i]),
                    "best on pairs": str(sum(t["best"] == p for t in table.values())),
                }
                for i, p in enumerate(m.policies)
            }
            lines += ["", markdown_table(agg, ["median over pairs", "worst pair", "best on pairs"], "policy")]
    if failed:
        lines += ["", "## Failed pairs", ""] + [f"- `{n}`: {e}" for n, e in failed.items()]
    return "\n".join(lines) + "\n"


def _nan_stat(fn: Callable[[np.ndarray], Any], x: np.ndarray) -> float:
    return float(fn(x)) if np.isfinite(x).any() else math.nan
