"""``vprfuse sweep`` against the serial loop it replaces: 8 query logs x 6 policies, and Dask's cost per task.

Run ``python -m benchmarks.bench_sweep [--quick]``. The benchmark writes four synthetic worlds (office and campus,
two seeds) as ROS1 bags, one reference and two query logs each (normal and adverse), trains an MLP monitor on a
training world, and times, on the same bags in the same run:

* the serial loop it replaces: ``vprfuse compare`` on each (reference, query) pair in turn, each reading both
  bags, as a shell loop does (a new process each), and as calls in this process (no process starts: the
  stricter baseline);
* ``vprfuse sweep --workers 1`` and ``--workers N`` (default 2) on the same pairs, each into a fresh folder (so
  each extracts every distinct bag once, and includes the start of its embedded cluster);
* the cost per task: the round trip of a no-op task on a warm cluster of N workers, and what the sweep at one
  worker spends beyond its tasks' own time, per task.

First, the per-log costs: one pair of ``--log-minutes`` logs (reference and query bags) is extracted, matched,
localized with the 6 policies and written, step by step in this process; the benchmark scales them to 1,000
one-hour query logs on N workers (docs/scaling.md explains the model).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_SPEEDUP = 1.6
POLICIES = ["ungated", "gated", "soft", "robust:cauchy", "gated+cauchy", "oracle"]
TOPICS = {"image": "/camera/image_raw", "odom": "/odom", "gt": "/ground_truth/odom"}


def make_data(root: Path, length_m: float, epochs: int) -> tuple[Path, list[tuple[str, str, str]]]:
    """Bags of four worlds and a monitor; returns the monitor path and (name, reference, query) per pair."""
    from vprfuse.datasets.synthetic import make_pair, write_world
    from vprfuse.integrity.training import train_monitor

    pairs = []
    for seed in (0, 1):
        folder = root / f"seed{seed}"
        write_world(
            folder, seed=seed, presets=["office", "campus"], conditions=["normal", "adverse"], length_m=length_m
        )
        for entry in json.loads((folder / "manifest.json").read_text())["pairs"]:
            name = f"{entry['preset']}-{entry['condition']}-s{seed}"
            pairs.append((name, str(folder / entry["reference"]), str(folder / entry["query"])))
    train = make_pair("office-train", "normal", seed=5, length_m=length_m, descriptor="hog")
    monitor, _ = train_monitor([(train.reference, train.query, 0.5)], epochs=epochs, progress=False)
    return monitor.save(root / "mlp.npz"), pairs


def write_manifest(path: Path, monitor: Path, pairs: list[tuple[str, str, str]], modes: list[str]) -> Path:
    lines = [f"policies = {json.dumps(POLICIES)}", f"modes = {json.dumps(modes)}", f'monitor = "{monitor}"']
    lines += ["tolerance = 0.5", "[topics]", *(f'{k} = "{v}"' for k, v in TOPICS.items())]
    for name, ref, qry in pairs:
        lines += ["[[pairs]]", f'name = "{name}"', f'reference = "{ref}"', f'query = "{qry}"']
    path.write_text("\n".join(lines) + "\n")
    return path


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the embedded cluster's workers, once closed)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def serial_loop(
    root: Path, monitor: Path, pairs: list[tuple[str, str, str]], modes: list[str], processes: bool
) -> tuple[float, float]:
    """``vprfuse compare`` on each pair in turn: a new process each (a shell loop), or calls in this process."""
    from vprfuse.app.cli import main

    flags = [x for k, v in TOPICS.items() for x in (f"--{k}-topic", v)]
    t0, c0 = time.perf_counter(), _cpu_s()
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null), contextlib.redirect_stderr(null):
        for name, ref, qry in pairs:
            for mode in modes:
                args = ["compare", "--reference", ref, "--query", qry, "--monitor", str(monitor), "--mode", mode]
                args += ["--policies", ",".join(POLICIES), "--tolerance", "0.5", *flags]
                args += ["--out", str(root / name / mode)]
                if processes:
                    cmd = [sys.executable, "-m", "vprfuse.app.cli", *args]
                    rc = subprocess.call(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                else:
                    rc = main(args)
                if rc != 0:
                    raise SystemExit(f"bench_sweep: compare failed on {name}")
    return time.perf_counter() - t0, _cpu_s() - c0


def run_sweep(manifest: Path, out: Path, workers: int) -> tuple[float, float, dict]:
    from vprfuse.app.sweep import sweep

    t0, c0 = time.perf_counter(), _cpu_s()
    rows = sweep(manifest, out, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    if any(r["status"] != "ok" for r in rows):
        raise SystemExit(f"bench_sweep: a pair failed: {next(r['error'] for r in rows if r['status'] != 'ok')}")
    return wall, _cpu_s() - c0, json.loads((out / "sweep.json").read_text())


def per_log_costs(root: Path, minutes: float, monitor: Path, modes: list[str]) -> dict[str, float]:
    """Seconds of each step of one pair of ``minutes``-long logs (reference and query), in this process."""
    from vprfuse.app.inputs import bag_settings, load_monitors, read_bag
    from vprfuse.app.outputs import write_comparison
    from vprfuse.datasets.bags import write_bag
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.compare import Comparison, run_policy

    pair = make_pair("campus", "adverse", seed=7, length_m=minutes * 60 * 0.5)  # ~0.5 m/s
    paths = [write_bag(tr, root / f"{role}.bag") for role, tr in (("ref", pair.reference), ("qry", pair.query))]
    settings = bag_settings(TOPICS, {})
    out: dict[str, float] = {}
    t0 = time.perf_counter()
    ref, qry = (read_bag(p, settings) for p in paths)
    out["extract_s"] = (time.perf_counter() - t0) / 2
    out["frames"] = (len(ref) + len(qry)) / 2
    t0 = time.perf_counter()
    obs = observe(ref, qry, load_monitors(monitor), 0.5, workers=1)  # as in a single-threaded worker
    out["match_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    comps = {m: Comparison(obs) for m in modes}
    for m, comp in comps.items():
        for policy in POLICIES:
            try:
                comp.results[policy] = run_policy(obs, policy, mode=m)
            except Exception as exc:  # a failure is a finding to report, not a reason to lose the other figures
                print(
                    f"  per-log costs: {policy} ({m}) FAILED: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
                )
    out["localize_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for m, c in comps.items():
        write_comparison(root / "cost" / m, c)
    out["write_s"] = time.perf_counter() - t0
    return out


def noop(x: int) -> int:
    return x


def noop_round_trip(workers: int, n_tasks: int) -> float:
    """Seconds per no-op task, submitted together, on a warm embedded cluster."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None, silence_logs=logging.ERROR) as c,
        Client(c) as client,
    ):
        client.gather(client.map(noop, range(20), pure=False))  # warm
        t0 = time.perf_counter()
        client.gather(client.map(noop, range(n_tasks), pure=False))
        return (time.perf_counter() - t0) / n_tasks


def print_estimate(cost: dict[str, float], minutes: float, workers: int, logs: int = 1000, routes: int = 10) -> None:
    """Scale the measured per-log costs to ``logs`` one-hour query logs on ``routes`` one-hour references.

    Extraction, localization and outputs grow linearly with the frames; matching with query x reference frames.
    """
    k = 60.0 / minutes
    pair_s = cost["match_s"] * k**2 + (cost["localize_s"] + cost["write_s"]) * k
    extract_s = cost["extract_s"] * k
    total = (logs + routes) * extract_s + logs * pair_s
    print(f"\nestimate, {logs} one-hour query logs against {routes} one-hour references (from the costs above):")
    print(f"  per log: extraction {extract_s:.0f} s, pair task {pair_s:.0f} s; total {total / 3600:.1f} CPU-core hours")
    for n in sorted({workers, 16, 64, 256}):
        print(f"  {n:>4} single-threaded workers: {total / n / 3600:7.2f} h")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length-m", type=float, default=120.0, help="route length of each world (m, >= 20)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--modes", nargs="+", default=["smooth"], choices=["smooth", "causal"])
    parser.add_argument("--epochs", type=int, default=10, help="MLP monitor training epochs")
    parser.add_argument("--log-minutes", type=float, default=20.0, help="log length for the per-log costs")
    parser.add_argument("--quick", action="store_true", help="20 m worlds, 2 epochs, 2-minute logs (a smoke run)")
    args = parser.parse_args(argv)
    if args.quick:
        args.length_m, args.epochs, args.log_minutes = 20.0, 2, 2.0

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        root = Path(tmp)
        monitor, pairs = make_data(root / "data", args.length_m, args.epochs)
        manifest = write_manifest(root / "sweep.toml", monitor, pairs, args.modes)
        n_pol = len(POLICIES) * len(args.modes)
        cost = per_log_costs(root, args.log_minutes, monitor, args.modes)
        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"sweep benchmark: {len(pairs)} query logs x {n_pol} policy-modes, {args.length_m:g} m routes")
        t_shell, c_shell = serial_loop(root / "shell", monitor, pairs, args.modes, processes=True)
        t_serial, c_serial = serial_loop(root / "serial", monitor, pairs, args.modes, processes=False)
        t_one, c_one, rec_one = run_sweep(manifest, root / "sweep1", 1)
        t_n, c_n, rec_n = run_sweep(manifest, root / f"sweep{args.workers}", args.workers)
        per_task = noop_round_trip(args.workers, 200)

        tasks = [p["seconds"] for p in rec_one["pairs"].values()] + [i["seconds"] for i in rec_one["inputs"].values()]
        beyond = (t_one - rec_one["cluster_start_s"] - sum(tasks)) / len(tasks)
        w = 44
        print(f"\n{'run':<{w}}{'wall s':>9}{'x shell loop':>14}{'x in-process':>14}{'CPU s':>9}")
        for label, t, c in (
            ("shell loop: vprfuse compare, a process each", t_shell, c_shell),
            ("in-process loop of compare (no starts)", t_serial, c_serial),
            ("sweep --workers 1", t_one, c_one),
            (f"sweep --workers {args.workers}", t_n, c_n),
        ):
            print(f"{label:<{w}}{t:>9.2f}{t_shell / t:>14.2f}{t_serial / t:>14.2f}{c:>9.1f}")
        verdict = "met" if t_shell / t_n >= TARGET_SPEEDUP else "NOT met"
        print(f"\ntarget: sweep --workers {args.workers} >= {TARGET_SPEEDUP}x the shell loop: {verdict}")
        print(f"(CPU s: this process and its finished child processes; {os.cpu_count()} CPUs seen)")
        print(f"sweep --workers {args.workers} vs --workers 1: {t_one / t_n:.2f}x")
        print(f"cluster start: {rec_one['cluster_start_s']:.2f} s (1 worker), {rec_n['cluster_start_s']:.2f} s")
        print(f"no-op task round trip on a warm {args.workers}-worker cluster: {per_task * 1e3:.2f} ms per task")
        print(f"sweep time beyond its {len(tasks)} tasks (1 worker, start excluded): {beyond:.3f} s per task")
        print(f"\nper-log costs, one pair of {args.log_minutes:g}-minute logs ({cost['frames']:.0f} frames each):")
        for k in ("extract_s", "match_s", "localize_s", "write_s"):
            print(f"  {k.removesuffix('_s'):<10}{cost[k]:>9.2f} s" + ("  (per log)" if k == "extract_s" else ""))
        print(f"  peak resident memory of this process until then (imports included): {rss_mb:.0f} MB")
        print_estimate(cost, args.log_minutes, args.workers)


if __name__ == "__main__":  # the embedded cluster's worker processes import this module
    main()
