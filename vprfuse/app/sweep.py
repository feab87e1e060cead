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
import json
import math
import os
import shutil
import sys
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vprfuse import __version__
from vprfuse.app.manifest import PairSpec, SweepManifest, load_manifest, localizer_config
from vprfuse.app.sweep_cluster import ALLOWED_FAILURES, INSTALL_HINT, check_scheduler, dask_client, one_line
from vprfuse.app.sweep_tasks import (
    PAIR_RECORD,
    SWEEP_COLUMNS,
    Prepared,
    digest,
    pair_row,
    prepare_input,
    run_pair,
    safe_name,
)
from vprfuse.errors import ConfigError
from vprfuse.fileio import (
    LOCK,
    atomic_file,
    folder_lock,
    foreign_files,
    is_output_dir,
    marker_info,
    not_output_reason,
    write_marker,
)
from vprfuse.fusion.evaluation.compare import markdown_table

__all__ = ["ALLOWED_FAILURES", "INSTALL_HINT", "SWEEP_COLUMNS", "Prepared", "prepare_input", "run_pair", "sweep"]

_RUN_RECORD = "sweep.json"  # per sweep folder (the folder itself is marked by vprfuse.fileio.MARKER)


def _announce(m: SweepManifest, progress: bool) -> None:
    """Say the sweep's size before it starts: a grid of 100,000 runs should not be a surprise an hour later."""
    n = len(m.pairs) * len(m.policies) * len(m.modes)
    if progress:
        print(
            f"sweep: {len(m.pairs)} pair(s) x {len(m.policies)} policies x {len(m.modes)} mode(s) = {n} run(s)",
            flush=True,
        )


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
        with dask_client(scheduler, workers, allowed_failures) as client:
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
                    ident = (spec.path, digest(spec.settings))
                    if ident not in inputs:
                        key = f"vprfuse-input-{safe_name(Path(spec.path).name)}-{len(inputs)}-{run_id}"
                        inputs[ident] = client.submit(prepare_input, spec, str(cache), key=key, pure=False)
            futures = {}
            for i, pair in enumerate(m.pairs):
                ref = inputs[(pair.reference.path, digest(pair.reference.settings))]
                qry = inputs[(pair.query.path, digest(pair.query.settings))]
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
                if o["status"] == "error" and (pairs_dir / name / PAIR_RECORD).exists():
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
                outcomes[name] = {"status": "error", "error": one_line(exc), "resumed": False, "seconds": None}
            fut.release()
            bar.set_postfix(failed=failed)
            bar.update()
    return outcomes


def _pair_rows(pair: PairSpec, m: SweepManifest, outcome: Mapping[str, Any]) -> list[dict[str, Any]]:
    if outcome["status"] == "ok":
        by = {(r["policy"], r["mode"]): r for r in outcome["rows"]}
        return [by[(p, mode)] for p in m.policies for mode in m.modes]
    return [pair_row(pair, p, mode, outcome["error"]) for p in m.policies for mode in m.modes]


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
