"""The long-route step of ``vprfuse demo``: localizing where most VPR matches are wrong.

Two routes, each compared causal and smoothed: a long synthetic campus route under the adverse condition (drifting
odometry, the demo's own monitor) and, where ``../shared/data`` holds it, the Nordland test route (real
images, summer reference, winter query, its own monitor trained on the places before it). Written to
``<out>/long_route/<route>-<mode>/`` like every other comparison, plus ``long_route/report.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vprfuse.app.outputs import write_comparison
from vprfuse.fusion.core.policies import policy_set
from vprfuse.fusion.evaluation.compare import compare, markdown_table

#: What the step compares: graph and filter baselines, the topometric policies, and the ground-truth gate.
LONG_ROUTE_POLICIES = policy_set("long")
COLUMNS = ("along_track_mean_m", "along_track_median_m", "along_track_max_m", "localized_fraction")


def _routes(monitor: Any, quick: bool, seed: int, descriptor: str) -> dict[str, Any]:
    from vprfuse.datasets.public import shared_data_root
    from vprfuse.fusion.evaluation.routes import nordland_pair, nordland_route, synthetic_route, train_route_monitor

    length_m = 80.0 if quick else 500.0
    routes = {"campus-long": synthetic_route(length_m, monitor=monitor, seed=seed + 3, descriptor=descriptor)}
    if (shared_data_root() / "nordland").is_dir():
        n = 200 if quick else 1788
        train = [nordland_pair(0, 1, n, descriptor=descriptor)]
        nordland_monitor = train_route_monitor(train, epochs=3 if quick else 50, seed=seed)
        routes["nordland"] = nordland_route(monitor=nordland_monitor, n_places=n, start=n, descriptor=descriptor)
    return routes


def run_long_route(
    out_dir: Path, monitor: Any, quick: bool = False, seed: int = 0, progress: bool = True, descriptor: str = "hog"
) -> dict[str, dict[str, dict[str, float]]]:
    """Compare :data:`LONG_ROUTE_POLICIES` on the long routes; ``{route-mode: {policy: metrics}}``.

    Parameters
    ----------
    out_dir : Path
        A new folder (inside the demo's atomic output).
    monitor : Monitor
        The demo's MLP, for the synthetic route.
    descriptor : str
        The demo's image descriptor (the monitor's): both routes are described with it.
    """
    tables: dict[str, dict[str, dict[str, float]]] = {}
    lines = ["# Long routes: most best matches wrong", ""]
    for name, obs in _routes(monitor, quick, seed, descriptor).items():
        for mode in ("causal", "smooth"):
            key = f"{name}-{mode}"
            comp = compare(obs, LONG_ROUTE_POLICIES, mode=mode, progress=progress)
            write_comparison(out_dir / key, comp, extra={"route": name, "mode": mode})
            tables[key] = comp.table()
            head = (
                f"### {key}  ({len(obs)} frames, {obs.ref_arclength_m[-1]:.0f} m route, "
                f"VPR in tolerance {obs.verdicts['oracle'].mean():.1%})"
            )
            print(f"\n{head}\n\n{markdown_table(tables[key], COLUMNS)}", flush=True)
            lines += [head, "", markdown_table(tables[key], COLUMNS), ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    return tables
