"""``vprfuse demo``: the whole job on embedded synthetic worlds, as a user would do it with real bags.

1. Build the synthetic worlds (training routes and test routes, normal and adverse queries) and write them as bags
   (:func:`build_worlds`): office as ROS1 with raw images, campus as ROS2 mcap with compressed images, the hard
   corridor world as ROS2 sqlite3 with raw images.
2. Read every bag back into a traverse with HOG descriptors, or another registered one (:func:`read_pairs`,
   ``vprfuse extract``).
3. Train the monitors (:func:`train_monitors`, ``vprfuse train``): the MLP's layout, alpha and epochs chosen by
   leave-one-environment-out validation, its probabilities calibrated and its threshold set for 95 % held-out
   precision; the SVM and the N_P / N_R thresholds on the same matches.
4. Compare the ``"demo"`` policies of the registry on each test pair (:func:`compare_sets`, ``vprfuse compare``).
5. Run the paper's Experiments 1 and 2 (:func:`run_experiments`).
6. The long routes, where most matches are wrong (a long synthetic route and, when present, Nordland).
7. Print the tables and write ``report.md`` (:func:`_report`).

The worlds: ``office`` and ``campus`` (the paper's kinds of route), where a monitor-free robust back end already
reaches the oracle, and ``corridor`` (adverse query only), a loop with copied 20 m stretches that starts in one,
about a third of VPR matches in tolerance: the world where verification pays.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from vprfuse.app.outputs import atomic_output_dir, estimate_xy, write_json
from vprfuse.fusion.core.policies import policy_set
from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, markdown_table

DESCRIPTOR = "hog"
#: The headline figure: the hard world, the monitor-free back ends against the monitor-aware ones and the oracle.
HEADLINE_SET = "corridor-adverse"
HEADLINE_POLICIES = ("ungated", "robust:cauchy", "gnc", "soft", "gated+cauchy", "oracle")
TEST_SETS = (
    ("office", "normal"),
    ("office", "adverse"),
    ("campus", "normal"),
    ("campus", "adverse"),
    ("corridor", "adverse"),
)
# Both conditions of each training route: normal-only training sets are ~95 % in tolerance, too few failures for
# the monitor to learn what a wrong match looks like (the paper's training sets were 13-47 % out of tolerance).
TRAIN_SETS = (
    ("office-train", "normal"),
    ("office-train", "adverse"),
    ("campus-train", "normal"),
    ("campus-train", "adverse"),
    ("corridor-train", "normal"),
    ("corridor-train", "adverse"),
)
#: The MLP configuration held-out selection chooses on the demo's training worlds (seed 0, HOG: leave one
#: environment out over every layout x alpha x epochs, mean held-out AP 0.966); the demo trains it directly, which
#: saves most of the training step, and ``vprfuse demo --select-monitor`` runs the whole selection again. Calibration
#: and the operating point are still fitted on held-out folds.
DEMO_MLP: dict[str, Any] = {"layout": "odo", "alpha": 1.0, "epochs": 3}
#: The policies every test set is compared on: the registry's "demo" set.
DEMO_POLICIES = policy_set("demo")
# the comparison columns, with the stricter "estimate within tolerance" precision before the localized fraction
SUMMARY_COLUMNS = (*METRIC_COLUMNS[:-1], "strict_precision", "localized_fraction")


@dataclass(frozen=True)
class World:
    """One synthetic preset of the demo, its query conditions and how its bags are written."""

    preset: str
    conditions: tuple[str, ...]
    bag_format: str
    image_format: str


def _worlds() -> tuple[World, ...]:
    """Every preset of :data:`TRAIN_SETS` and :data:`TEST_SETS`, with the conditions those use."""
    formats = {"office": ("ros1", "raw"), "campus": ("ros2-mcap", "compressed"), "corridor": ("ros2-sqlite", "raw")}
    out: dict[str, list[str]] = {}
    for preset, cond in (*TRAIN_SETS, *TEST_SETS):
        out.setdefault(preset, []).append(cond)
    return tuple(World(p, tuple(c), *formats[p.split("-")[0]]) for p, c in out.items())


WORLDS = _worlds()


def _log(msg: str) -> None:
    print(msg, flush=True)


def build_worlds(bags: Path, seed: int, length_m: float | None, progress: bool = True) -> dict[str, dict[str, Any]]:
    """Step 1, worlds -> bags: write every world of :data:`WORLDS` under ``bags/<preset>/``; their manifests."""
    from vprfuse.datasets.synthetic import write_world

    manifests = {}
    for w in WORLDS:
        write_world(
            bags / w.preset,
            format=w.bag_format,
            seed=seed,
            presets=(w.preset,),
            conditions=w.conditions,
            image_format=w.image_format,
            length_m=length_m,
            progress=progress,
        )
        manifests[w.preset] = json.loads((bags / w.preset / "manifest.json").read_text())
    return manifests


def read_pairs(
    bags: Path,
    manifests: dict[str, dict[str, Any]],
    trav_dir: Path,
    progress: bool = True,
    descriptor: str = DESCRIPTOR,
) -> dict[tuple[str, str], tuple[Any, Any, float]]:
    """Step 2, bags -> traverses: read every bag back with ``descriptor`` descriptors, save it under ``trav_dir``.

    Returns ``{(preset, condition): (reference, query, tolerance_m)}``; a reference shared by two conditions is read
    once.
    """
    from vprfuse.datasets.bags import read_traverse

    trav_dir.mkdir(parents=True, exist_ok=True)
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

    jobs = [(p, e) for p, m in manifests.items() for e in m["pairs"]]
    for preset, entry in tqdm(jobs, desc="extract", unit="pair", disable=not progress):
        root = bags / preset
        tol = float(entry["tolerance_m"])
        ref = extract(root / entry["reference"], manifests[preset]["topics"], tol)
        qry = extract(root / entry["query"], manifests[preset]["topics"], tol)
        pairs[(preset, entry["condition"])] = (ref, qry, tol)
    return pairs


def train_monitors(
    pairs: dict[tuple[str, str], tuple[Any, Any, float]],
    out: Path,
    seed: int,
    epochs: int | None,
    progress: bool,
    select: bool = True,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Step 3: the monitors through the one training entry point (what ``vprfuse train`` runs), saved in ``out``.

    The MLP is calibrated and given its operating point by leave-one-environment-out validation, and with ``select``
    also chosen by it (every layout x alpha x epochs; without, :data:`DEMO_MLP` is trained directly); the SVM and
    the N_P / N_R thresholds are fitted on the same matches. ``epochs`` (quick mode) fixes the epochs and alpha 1.
    Returns the gates ``{"monitor", "svm", "np", "nr"}`` and the training facts for the report.
    """
    from vprfuse.integrity.training import train_monitor, training_set

    train = [pairs[k] for k in TRAIN_SETS]
    ts = training_set(train, environments=[preset.split("-")[0] for preset, _ in TRAIN_SETS], progress=progress)
    kw: dict[str, Any] = {} if select else dict(DEMO_MLP)
    if epochs:
        kw |= {"epochs": epochs, "alpha": 1.0}
    mlp, report = train_monitor(ts, "mlp", seed=seed, progress=progress, **kw)
    _log(str(report))
    svm, _ = train_monitor(ts, "svm", progress=progress)
    n_p, np_report = train_monitor(ts, "np", reference=mlp, progress=progress)
    n_r, _ = train_monitor(ts, "nr", reference=mlp, progress=progress)
    cal = np_report.naive
    out.mkdir()
    for name, m in (("mlp", mlp), ("svm", svm), ("np", n_p), ("nr", n_r)):
        m.save(out / f"{name}.npz")
    info = {
        "samples": int(len(ts.labels)),
        "in_tolerance_share": float(ts.labels.mean()),
        "epochs": mlp.epochs,
        "alpha": mlp.alpha,
        "layout": mlp.layout,
        "threshold": float(mlp.threshold),
        "selection": report.to_dict(),
        "n_p": float(cal.n_p),
        "n_r": float(cal.n_r),
        "final_loss": float(mlp.history_["loss"][-1]) if mlp.history_.get("loss") else None,
        "selected": select,
    }
    return {"monitor": mlp, "svm": svm, "np": n_p, "nr": n_r}, info


def compare_sets(
    pairs: dict[tuple[str, str], tuple[Any, Any, float]],
    monitors: dict[str, Any],
    out: Path,
    progress: bool = True,
) -> dict[str, dict[str, dict[str, float]]]:
    """Step 4, comparisons: every :data:`DEMO_POLICIES` policy on each test pair, written under ``out/compare/``.

    Prints each set's table and draws the headline figure (``out/headline.png``); returns ``{set: {policy: metrics}}``.
    """
    from vprfuse.app.outputs import write_comparison
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.compare import compare

    tables: dict[str, dict[str, dict[str, float]]] = {}
    for preset, cond in TEST_SETS:
        ref, qry, tol = pairs[(preset, cond)]
        obs = observe(ref, qry, monitors, tol)
        comp = compare(obs, DEMO_POLICIES, progress=progress)
        name = f"{preset}-{cond}"
        write_comparison(out / "compare" / name, comp, extra={"set": name, "policies": list(DEMO_POLICIES)})
        tables[name] = comp.table()
        if name == HEADLINE_SET:
            _headline_figure(out / "headline.png", comp, name)
        _log(
            f"\n### {name}  (tolerance {tol:g} m, {len(qry)} query frames, "
            f"VPR in tolerance {obs.verdicts['oracle'].mean():.1%})\n"
        )
        _log(markdown_table(tables[name], SUMMARY_COLUMNS))
    return tables


def run_experiments(
    pairs: dict[tuple[str, str], tuple[Any, Any, float]],
    monitors: dict[str, Any],
    quick: bool,
    seed: int,
    iterations: int,
) -> tuple[dict[str, Any], str, str]:
    """Step 5, the paper's Experiments 1 and 2 on the test sets; returns ``(results, exp1 markdown, exp2 markdown)``."""
    from vprfuse.fusion.evaluation.experiments import (
        ExperimentSet,
        exp1_table,
        exp2_table,
        experiment_1,
        experiment_2,
        format_markdown,
    )

    methods = {k: monitors[k] for k in ("np", "nr", "svm", "monitor")}
    esets = {f"{p}-{c}": ExperimentSet(*pairs[(p, c)]) for p, c in TEST_SETS}
    lengths = (5.0, 10.0, 25.0) if quick else (5.0, 10.0, 25.0, 50.0)
    e1 = experiment_1(esets, methods, slice_lengths_m=lengths, iterations=iterations, seed=seed)
    e2 = experiment_2(esets, methods)
    results = {
        "experiment_1": exp1_table(e1, by="aggregate"),
        "experiment_2": exp2_table(e2, which="both", by="aggregate"),
    }
    e1_md = format_markdown(results["experiment_1"])
    e2_md = format_markdown(results["experiment_2"])
    _log("\n### Experiment 1 (goal-zone missions, all sets and lengths)\n\n" + e1_md)
    _log("\n### Experiment 2 (History-of-Queries, 1.5 m)\n\n" + e2_md)
    return results, e1_md, e2_md


def run_demo(
    out_dir: str | os.PathLike[str] = "demo_out",
    quick: bool = False,
    seed: int = 0,
    force: bool = False,
    progress: bool = True,
    descriptor: str = DESCRIPTOR,
    select_monitor: bool | None = None,
) -> dict[str, Any]:
    """Run the demo; returns ``{"tables": {set: {policy: metrics}}, "experiment_1": ..., "experiment_2": ...,
    "step_s": {step: wall seconds}}``.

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
    select_monitor : bool, optional
        Choose the MLP's layout, alpha and epochs by held-out validation (the slowest step) instead of training
        :data:`DEMO_MLP`; default only for a descriptor other than HOG, for which that configuration was chosen.
    """
    from vprfuse.app.demo_long_route import run_long_route
    from vprfuse.datasets.descriptors import get_descriptor

    get_descriptor(descriptor)  # an unknown name or a missing optional package fails before any work
    t_start = time.perf_counter()
    length_m = 40.0 if quick else None
    epochs = 5 if quick else None
    iterations = 5 if quick else 25
    select = descriptor != DESCRIPTOR if select_monitor is None else bool(select_monitor)
    steps: dict[str, float] = {}

    def step(name: str, message: str) -> None:
        steps[name] = time.perf_counter()
        _log(message)

    with atomic_output_dir(out_dir, force=force) as tmp:
        step("worlds", "[1/6] building synthetic worlds and writing them as bags")
        manifests = build_worlds(tmp / "bags", seed, length_m, progress)
        step("extract", f"[2/6] reading the bags back with rosbags and computing {descriptor.upper()} descriptors")
        pairs = read_pairs(tmp / "bags", manifests, tmp / "traverses", progress, descriptor)
        how = "model selection over held-out environments" if select else "the configuration selection chose"
        step("train", f"[3/6] training the monitor ({how}), the SVM and thresholds")
        monitors, train_info = train_monitors(pairs, tmp / "monitors", seed, epochs, progress, select)
        step("compare", "[4/6] comparing localization policies on every test pair")
        tables = compare_sets(pairs, monitors, tmp, progress)
        step("experiments", "[5/6] the paper's Experiments 1 and 2")
        experiments, e1_md, e2_md = run_experiments(pairs, monitors, quick, seed, iterations)
        step("long_route", "[6/6] long routes, most matches wrong: a long synthetic route and, if present, Nordland")
        long_route = run_long_route(
            tmp / "long_route", monitors["monitor"], quick=quick, seed=seed, progress=progress, descriptor=descriptor
        )
        ends = [*list(steps.values())[1:], time.perf_counter()]
        step_s = {k: round(end - start, 1) for (k, start), end in zip(steps.items(), ends, strict=True)}
        result = {
            "tables": tables,
            "long_route": long_route,
            "training": train_info,
            **experiments,
            "seed": seed,
            "quick": quick,
            "descriptor": descriptor,
            "wall_s": time.perf_counter() - t_start,
            "step_s": step_s,
        }
        write_json(tmp / "results.json", result)
        (tmp / "report.md").write_text(_report(tables, train_info, e1_md, e2_md, result["wall_s"], quick, descriptor))
    _log(
        f"\nwrote {out_dir}/report.md, compare/<set>/ (metrics, CSV, TUM, figures), monitors/, traverses/, bags/ "
        f"in {result['wall_s']:.0f} s ({', '.join(f'{k} {v:.0f} s' for k, v in step_s.items())})"
    )
    return result


def _headline_figure(path: Path, comp: Any, name: str) -> None:
    """The headline policies' trajectories over the reference: what verification does, in one picture (README)."""
    from vprfuse.app import plots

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
    chosen = (
        "chosen by held-out validation"
        if train.get("selected", True)
        else "the configuration held-out validation chose on these worlds, trained directly (--select-monitor "
        "reruns the selection)"
    )
    lines = [
        "# vprfuse demo report",
        "",
        f"Synthetic office, campus and corridor worlds{' (quick mode: 40 m routes)' if quick else ''}; "
        f"{descriptor.upper()} descriptors; "
        f"MLP monitor trained on {train['samples']} fused training samples "
        f"({train['in_tolerance_share']:.1%} in tolerance; "
        f"{chosen}: "
        f"layout {train['layout']}, "
        f"alpha {train['alpha']:g}, {train['epochs']} epochs, threshold {train['threshold']:.3f}); "
        f"N_P = {train['n_p']:.4f}, N_R = {train['n_r']:.4f}. Run time {wall_s:.0f} s.",
        "",
        "Columns: along-track error over localized frames (m), unaligned APE RMSE (m), the paper's Experiment-2 "
        "precision/recall, the stricter share of localized frames within tolerance, and the localized fraction.",
        "",
        "`corridor-adverse` is the hard world: a loop with copied 20 m stretches (the route starts in one), adverse "
        "query, about a third of VPR matches in tolerance. A wrong match there agrees with its neighbours, so a "
        "robust kernel without a monitor can lock onto the copy; compare `robust:cauchy` and `gnc` with `soft`, "
        "`gated+cauchy` and `oracle`.",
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
