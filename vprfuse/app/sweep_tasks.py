"""The tasks of ``vprfuse sweep`` (:mod:`vprfuse.app.sweep`), run on the Dask workers: one input prepared (a bag
extracted once into the cache), one pair compared and written, and the key and record that let a resumed sweep keep
a pair done with the same inputs and settings."""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vprfuse import __version__
from vprfuse.app.inputs import content_digest, load_monitors, read_bag
from vprfuse.app.manifest import InputSpec, PairSpec, localizer_config
from vprfuse.fileio import atomic_dir
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS

__all__ = ["SWEEP_COLUMNS", "Prepared", "prepare_input", "run_pair"]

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

#: A pair folder's record of its rows and key.
PAIR_RECORD = "result.json"
_NUMERIC = (*METRIC_COLUMNS, "gate_accepted_share", "wall_s")


@dataclass(frozen=True)
class Prepared:
    """An input ready for pair tasks: the traverse file to read and the key of its content and settings."""

    path: str
    key: str
    source: str
    seconds: float
    cached: bool


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def prepare_input(spec: InputSpec, cache_dir: str) -> Prepared:
    """Task: hash one input; a bag is extracted into ``cache_dir`` unless a traverse of the same key is there."""
    t0 = time.perf_counter()
    key = digest({"content": content_digest(spec.path), "settings": spec.settings})
    if not spec.is_bag:
        return Prepared(spec.path, key, spec.path, time.perf_counter() - t0, cached=False)
    out = Path(cache_dir) / f"{safe_name(Path(spec.path).stem)}-{key[:16]}.npz"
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
    return digest(settings)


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
        return json.loads((folder / PAIR_RECORD).read_text())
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
                pair_row(pair, r["policy"], r["mode"]) | {k: _number_or_nan(r.get(k)) for k in _NUMERIC}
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
            rows.append(pair_row(pair, policy, mode) | {k: float(metrics.get(k, math.nan)) for k in _NUMERIC})
    with atomic_dir(folder, replace=True) as tmp:
        for mode, comp in comps.items():
            extra = {
                "policies": list(policies),
                "mode": mode,
                "odometry_bias": config.graph.odometry_bias,
                "standardise_candidates": standardise,
            }
            write_comparison(tmp / mode, comp, extra=extra, localizer=config)
        write_json(tmp / PAIR_RECORD, {"pair": pair.name, "key": key, "version": __version__, "rows": rows})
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


def pair_row(pair: PairSpec, policy: str, mode: str, error: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {"pair": pair.name, "reference": pair.reference.label, "query": pair.query.label}
    row |= {"policy": policy, "mode": mode} | {k: math.nan for k in _NUMERIC}
    return row | {"status": "error" if error else "ok", "error": error}
