"""``vprfuse demo``: the whole job on embedded synthetic worlds, as a user would do it with real bags.

1. Build the synthetic office and campus worlds (training routes and test routes, normal and adverse queries) and
   write them as bags: office as ROS1 with raw images, campus as ROS2 mcap with compressed images.
2. Read every bag back into a traverse with HOG descriptors, or another registered one (``vprfuse extract``).
3. Train the MLP monitor on the fused training pairs (``vprfuse train``: layout, alpha and epochs chosen by
   leave-one-environment-out validation, calibrated probabilities, threshold for 95 % held-out precision), plus the
   SVM and the N_P / N_R thresholds.
4. Compare every localization policy on each test pair (``vprfuse compare``) and run the paper's Experiments 1
   and 2; print the tables and write ``report.md``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from vprfuse.fusion.app.outputs import atomic_output_dir, estimate_xy, write_json
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, markdown_table

DESCRIPTOR = "hog"
HEADLINE_SET = "campus-adverse"
HEADLINE_POLICIES = ("ungated", "gated", "gated+cauchy", "hoq-reference")
TEST_SETS = (("office", "normal"), ("office", "adverse"), ("campus", "normal"), ("campus", "adverse"))
# Both conditions of each training route: normal-only training sets are ~95 % in tolerance, too few failures for
# the monitor to learn what a wrong match looks like (the paper's training sets were 13-47 % out of tolerance).
TRAIN_SETS = (
    ("office-train", "normal"),
    ("office-train", "adverse"),
    ("campus-train", "normal"),
    ("campus-train", "adverse"),
)
DEMO_POLICIES = (
    "ungated",
    "gated",
    "soft",
    "robust:cauchy",
    "gnc",
    "gated+cauchy",
    "svm",
    "np",
    "nr",
    "hoq",
    "hoq-reference",
    "ekf-gated+chi2+rts",
    "topo",
    "topo+graph",
    "oracle",
)
# the comparison columns, with the stricter "estimate within tolerance" precision before the localized fraction
SUMMARY_COLUMNS = (*METRIC_COLUMNS[:-1], "strict_precision", "localized_fraction")


def _log(msg: str) -> None:
    print(msg, flush=True)


def run_demo(
    out_dir: str | os.PathLike[str] = "demo_out",
    quick: bool = False,
    seed: int = 0,
    force: bool = False,
    progress: bool = True,
    descriptor: str = DESCRIPTOR,
) -> dict[str, Any]:
    """Run the demo; returns ``{"tables": {set: {policy: metrics}}, "experiment_1": ..., "experiment_2": ...}``.

    Parameters
    ----------
    out_dir : path-like
        Written atomically (all or nothing); must not exist unless ``force``.
    quick : bool
        Short routes (40 m) and few epochs: a smoke run of the same steps in well under a minute.
    seed : int
        Seeds the worlds, the training and the missions; the same seed gives the same numbers.
    descriptor : str
        Image descriptor registry name (default ``"hog"``; ``"cnn"`` needs ``vprfuse[cnn]``).
    """
    from vprfuse.datasets.bags import read_traverse
    from vprfuse.datasets.descriptors import get_descriptor
    from vprfuse.datasets.synthetic import write_world
    from vprfuse.fusion.app.outputs import write_comparison
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.compare import compare
    from vprfuse.fusion.evaluation.experiments import (
        exp1_table,
        exp2_table,
        experiment_1,
        experiment_2,
        format_markdown,
    )
    from vprfuse.integrity.training import train_monitor, training_set

    get_descriptor(descriptor)  # an unknown name or a missing optional package fails before any work
    t_start = time.perf_counter()
    length_m = 40.0 if quick else None
    epochs = 3 if quick else None
    iterations = 5 if quick else 25
    with atomic_output_dir(out_dir, force=force) as tmp:
        # 1. worlds -> bags
        _log("[1/4] building synthetic worlds and writing them as bags")
        bags = tmp / "bags"
        worlds = {}
        for env, fmt, image_format in (("office", "ros1", "raw"), ("campus", "ros2-mcap", "compressed")):
            for preset in (f"{env}-train", env):
                conds = ("normal", "adverse")
                write_world(
                    bags / preset,
                    format=fmt,
                    seed=seed,
                    presets=(preset,),
                    conditions=conds,
                    image_format=image_format,
                    length_m=length_m,
                    progress=progress,
                )
                worlds[preset] = json.loads((bags / preset / "manifest.json").read_text())

        # 2. bags -> traverses with descriptors
        _log(f"[2/4] reading the bags back with rosbags and computing {descriptor.upper()} descriptors")
        trav_dir = tmp / "traverses"
        trav_dir.mkdir()
        pairs: dict[tuple[str, str], tuple[Any, Any, float]] = {}
        cache: dict[Path, Any] = {}

        def extract(bag: Path, topics: dict[str, str], tolerance_m: float) -> Any:
            if bag not in cache:
                tr = read_traverse(
                    bag,
                    image_topic=topics["image"],
                    odom_topic=topics["odom"],
                    gt_topic=topics["gt"],
                    descriptor=descriptor,
                )
                tr.metadata["tolerance_m"] = tolerance_m
                tr.save(trav_dir / f"{bag.name.split('.')[0]}.npz")
                cache[bag] = tr
            return cache[bag]

        jobs = [(p, e) for p, m in worlds.items() for e in m["pairs"]]
        for preset, entry in tqdm(jobs, desc="extract", unit="pair", disable=not progress):
            root = bags / preset
            tol = float(entry["tolerance_m"])
            ref = extract(root / entry["reference"], worlds[preset]["topics"], tol)
            qry = extract(root / entry["query"], worlds[preset]["topics"], tol)
            pairs[(preset, entry["condition"])] = (ref, qry, tol)

        # 3. monitors: one training entry point (what 'vprfuse train' runs); the MLP is chosen, calibrated and given
        # its operating point by leave-one-environment-out validation, the baselines are fitted on the same matches
        _log("[3/4] training the monitor (model selection over held-out environments), the SVM and thresholds")
        train = [pairs[k] for k in TRAIN_SETS]
        ts = training_set(train, environments=[preset.split("-")[0] for preset, _ in TRAIN_SETS], progress=progress)
        quick_kw = {"epochs": epochs, "alpha": 1.0} if quick else {}
        mlp, report = train_monitor(ts, "mlp", seed=seed, progress=progress, **quick_kw)
        _log(str(report))
        svm, _ = train_monitor(ts, "svm", progress=progress)
        n_p, np_report = train_monitor(ts, "np", reference=mlp, progress=progress)
        n_r, _ = train_monitor(ts, "nr", reference=mlp, progress=progress)
        cal = np_report.naive
        labels = ts.labels
        mon_dir = tmp / "monitors"
        mon_dir.mkdir()
        for name, m in (("mlp", mlp), ("svm", svm), ("np", n_p), ("nr", n_r)):
            m.save(mon_dir / f"{name}.npz")
        monitors = {"monitor": mlp, "svm": svm, "np": n_p, "nr": n_r}
        train_info = {
            "samples": int(len(labels)),
            "in_tolerance_share": float(labels.mean()),
            "epochs": mlp.epochs,
            "alpha": mlp.alpha,
            "layout": mlp.layout,
            "threshold": float(mlp.threshold),
            "selection": report.to_dict(),
            "n_p": float(cal.n_p),
            "n_r": float(cal.n_r),
            "final_loss": float(mlp.history_["loss"][-1]) if mlp.history_.get("loss") else None,
        }

        # 4. compare policies on each test pair, then the paper's experiments
        _log("[4/4] comparing localization policies on every test pair")
        tables: dict[str, dict[str, dict[str, float]]] = {}
        for preset, cond in TEST_SETS:
            ref, qry, tol = pairs[(preset, cond)]
            obs = observe(ref, qry, monitors, tol)
            comp = compare(obs, DEMO_POLICIES, progress=progress)
            name = f"{preset}-{cond}"
            write_comparison(tmp / "compare" / name, comp, extra={"set": name, "policies": list(DEMO_POLICIES)})
            tables[name] = comp.table()
            if name == HEADLINE_SET:
                _headline_figure(tmp / "headline.png", comp, name)
            _log(
                f"\n### {name}  (tolerance {tol:g} m, {len(qry)} query frames, "
                f"VPR in tolerance {obs.verdicts['oracle'].mean():.1%})\n"
            )
            _log(markdown_table(tables[name], SUMMARY_COLUMNS))

        exp_monitors = {"np": n_p, "nr": n_r, "svm": svm, "monitor": mlp}
        sets = {f"{p}-{c}": pairs[(p, c)] for p, c in TEST_SETS}
        from vprfuse.fusion.evaluation.experiments import ExperimentSet

        esets = {k: ExperimentSet(r, q, t) for k, (r, q, t) in sets.items()}
        lengths = (5.0, 10.0, 25.0) if quick else (5.0, 10.0, 25.0, 50.0)
        e1 = experiment_1(esets, exp_monitors, slice_lengths_m=lengths, iterations=iterations, seed=seed)
        e2 = experiment_2(esets, exp_monitors)
        e1_md = format_markdown(exp1_table(e1, by="aggregate"))
        e2_md = format_markdown(exp2_table(e2, which="both", by="aggregate"))
        _log("\n### Experiment 1 (goal-zone missions, all sets and lengths)\n\n" + e1_md)
        _log("\n### Experiment 2 (History-of-Queries, 1.5 m)\n\n" + e2_md)

        from vprfuse.fusion.app.demo_long_route import run_long_route

        _log("\n[long routes] most matches wrong: the synthetic long route and, if present, Nordland")
        long_route = run_long_route(tmp / "long_route", mlp, quick=quick, seed=seed, progress=progress)
        result = {
            "tables": tables,
            "long_route": long_route,
            "training": train_info,
            "experiment_1": exp1_table(e1, by="aggregate"),
            "experiment_2": exp2_table(e2, which="both", by="aggregate"),
            "seed": seed,
            "quick": quick,
            "descriptor": descriptor,
            "wall_s": time.perf_counter() - t_start,
        }
        write_json(tmp / "results.json", result)
        (tmp / "report.md").write_text(_report(tables, train_info, e1_md, e2_md, result["wall_s"], quick, descriptor))
    _log(
        f"\nwrote {out_dir}/report.md, compare/<set>/ (metrics, CSV, TUM, figures), monitors/, traverses/, bags/ "
        f"in {result['wall_s']:.0f} s"
    )
    return result


def _headline_figure(path: Path, comp: Any, name: str) -> None:
    """Four policies' trajectories over the reference: what gating does, in one picture (the README figure)."""
    from vprfuse.fusion.app import plots

    est = {}
    for p in HEADLINE_POLICIES:
        m = comp.results[p].metrics
        est[f"{p}: mean {m['along_track_mean_m']:.2f} m, max {m['along_track_max_m']:.1f} m"] = estimate_xy(
            comp.results[p].estimate
        )
    obs = comp.obs
    plots.plot_trajectories(
        path,
        obs.ref_xyyaw[:, :2],
        est,
        obs.gt_xyyaw[:, :2],
        title=f"Synthetic {name}: VPR {obs.verdicts['oracle'].mean():.0%} in tolerance",
    )


def _report(
    tables: dict[str, dict[str, dict[str, float]]],
    train: dict[str, Any],
    e1_md: str,
    e2_md: str,
    wall_s: float,
    quick: bool,
    descriptor: str = DESCRIPTOR,
) -> str:
    lines = [
        "# vprfuse demo report",
        "",
        f"Synthetic office and campus worlds{' (quick mode: 40 m routes)' if quick else ''}; {descriptor.upper()} "
        "descriptors; "
        f"MLP monitor trained on {train['samples']} fused training samples "
        f"({train['in_tolerance_share']:.1%} in tolerance, alpha {train['alpha']:g}, {train['epochs']} epochs); "
        f"N_P = {train['n_p']:.4f}, N_R = {train['n_r']:.4f}. Run time {wall_s:.0f} s.",
        "",
        "Columns: along-track error over localized frames (m), unaligned APE RMSE (m), the paper's Experiment-2 "
        "precision/recall, the stricter share of localized frames within tolerance, and the localized fraction.",
        "",
    ]
    for name, t in tables.items():
        lines += [f"## {name}", "", markdown_table(t, SUMMARY_COLUMNS), "", f"Figures: `compare/{name}/figures/`.", ""]
    lines += [
        "## Experiment 1 (goal-zone missions)",
        "",
        e1_md,
        "",
        "## Experiment 2 (History-of-Queries)",
        "",
        e2_md,
        "",
    ]
    return "\n".join(lines)
