"""The ``vprfuse`` command line: a thin layer over the library (:mod:`vprfuse`, :mod:`vprfuse.fusion.app.demo`).

Exit codes: 0 success, 2 a user error (one line on stderr saying what and how to fix it), 1 an internal error.
Topic names and other defaults may come from a TOML file given with ``--config``::

    [topics]
    image = "/camera/image_raw/compressed"
    odom = "/odometry/wheel"
    gt = "/ground_truth/pose"
    [extract]
    descriptor = "hog"
    rate_hz = 10.0
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vprfuse import __version__
from vprfuse.errors import VprfuseError

_BAG_SUFFIXES = (".bag", ".mcap", ".db3")


# ---------------------------------------------------------------------------------------------------------------
# helpers shared by the subcommands
def _load_config(path: str | None) -> dict[str, Any]:
    if not path:
        return {}
    p = Path(path)
    if not p.exists():
        raise VprfuseError(f"{p}: config file not found")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise VprfuseError(f"{p}: not valid TOML ({exc})") from None


def _topics(args: argparse.Namespace) -> dict[str, Any]:
    cfg = _load_config(getattr(args, "config", None))
    topics = dict(cfg.get("topics", {}))
    ext = dict(cfg.get("extract", {}))
    for key in ("image", "odom", "gt", "descriptor"):
        flag = getattr(args, f"{key}_topic", None)
        if flag:
            topics[key] = flag
    if getattr(args, "descriptor", None):
        ext["descriptor"] = args.descriptor
    if getattr(args, "rate", None) is not None:
        ext["rate_hz"] = args.rate
    return {"topics": topics, "extract": ext}


def _load_traverse(path: str, args: argparse.Namespace, role: str):
    """A traverse file (.npz) or a bag read with the topic flags/config."""
    from vprfuse.datasets.traverse import Traverse

    p = Path(path)
    if not p.exists():
        raise VprfuseError(f"{p}: {role} not found (expected a traverse .npz from 'vprfuse extract' or a bag)")
    if p.suffix == ".npz":
        return Traverse.load(p)
    if p.is_dir() or p.suffix in _BAG_SUFFIXES:
        return _read_bag(p, args, role)
    raise VprfuseError(f"{p}: {role} must be a .npz traverse file or a bag (.bag, .mcap, .db3 or a ROS2 bag folder)")


def _read_bag(
    path: str | Path,
    args: argparse.Namespace,
    role: str = "bag",
    keep_images: bool | None = None,
    compute_descriptors: bool = True,
):
    """Read a bag into a traverse with the topic flags / config; images become descriptors (HOG by default)."""
    from vprfuse.datasets.bags import read_traverse
    from vprfuse.datasets.descriptors import get_descriptor

    cfg = _topics(args)
    t, e = cfg["topics"], cfg["extract"]
    what = "" if role == "bag" else f"the {role} is a bag; "
    if not t.get("odom"):
        raise VprfuseError(f"{path}: {what}give --odom-topic (or [topics] odom in --config); see 'vprfuse inspect'")
    if not t.get("image") and not t.get("descriptor"):
        raise VprfuseError(
            f"{path}: {what}give --image-topic or --descriptor-topic (VPR needs images or descriptors); "
            "see 'vprfuse inspect'"
        )
    name = e.get("descriptor", "hog") if compute_descriptors and t.get("image") and not t.get("descriptor") else None
    model = get_descriptor(name) if name else None  # an unknown name or a missing optional package: before reading
    tr = read_traverse(
        path,
        image_topic=t.get("image"),
        odom_topic=t["odom"],
        gt_topic=t.get("gt"),
        descriptor_topic=t.get("descriptor"),
        rate_hz=e.get("rate_hz", 10.0),
        descriptor=name,
        keep_images=bool(keep_images) if name is None and t.get("image") else keep_images,
        progress=True,
    )
    if model is not None:
        tr.metadata["descriptor_params"] = model.params
    if tr.descriptors is not None:
        tr.metadata["descriptor_dim"] = int(tr.descriptors.shape[1])
    return tr


def _check_out_file(out: Path, force: bool) -> None:
    from vprfuse.fusion.app.outputs import check_new_output

    check_new_output(out, force, what="file")


def _tolerance(args: argparse.Namespace, *traverses) -> float:
    if getattr(args, "tolerance", None) is not None:
        if args.tolerance <= 0:
            raise VprfuseError(f"--tolerance must be a positive number of metres, got {args.tolerance}")
        return float(args.tolerance)
    for tr in traverses:
        tol = tr.metadata.get("tolerance_m")
        if tol:
            return float(tol)
    raise VprfuseError("--tolerance is required (the traverses do not record one), e.g. --tolerance 1.0")


def _monitors(args: argparse.Namespace) -> dict[str, Any]:
    from vprfuse.integrity.monitor import load_monitor

    p = Path(args.monitor)
    if not p.exists():
        raise VprfuseError(f"{p}: monitor file not found; train one with 'vprfuse train'")
    monitors = {"monitor": load_monitor(p)}
    for spec in getattr(args, "baseline", None) or []:
        name, sep, path = spec.partition("=")
        if not sep or name not in ("svm", "np", "nr"):
            raise VprfuseError(f"--baseline {spec!r}: expected NAME=PATH with NAME one of svm, np, nr")
        if not Path(path).exists():
            raise VprfuseError(f"{path}: baseline monitor file not found")
        monitors[name] = load_monitor(path)
    return monitors


def _check_out_dir(args: argparse.Namespace) -> None:
    """Fail before any expensive work when the output directory is taken."""
    from vprfuse.fusion.app.outputs import check_new_output

    check_new_output(args.out, args.force)


def _check_policies(policies: Sequence[str], mode: str) -> None:
    """Every name known and able to run in ``mode``, before any work."""
    from vprfuse.fusion.core.policies import get_policy

    for p in policies:
        get_policy(p).run_mode(mode)


def _observe(args: argparse.Namespace):
    from vprfuse.fusion.core.observe import observe

    ref = _load_traverse(args.reference, args, "reference")
    qry = _load_traverse(args.query, args, "query")
    if ref.gt_xyyaw is None:
        raise VprfuseError(f"{args.reference}: the reference has no ground-truth poses; extract it with --gt-topic")
    return observe(ref, qry, _monitors(args), _tolerance(args, qry, ref), progress=True)


# ---------------------------------------------------------------------------------------------------------------
# subcommands
def cmd_inspect(args: argparse.Namespace) -> int:
    from vprfuse.datasets.bags import inspect

    info = inspect(args.bag)
    print(info)
    print("\nsuggested topics:")
    suggestion = {k: v for k, v in info.suggest_topics().items() if v}
    if not suggestion:
        print("  (no image, odometry or ground-truth topic recognised)")
    for k, v in suggestion.items():
        print(f"  --{k.removesuffix('_topic')}-topic {v}")
    return 0


def _whitening_source(args: argparse.Namespace):
    """The reference traverse whose whitening ``--whiten-from`` names, checked before any work (or None)."""
    from vprfuse.datasets.traverse import Traverse

    if args.whiten is not None and args.whiten_from:
        raise VprfuseError("--whiten and --whiten-from: fit a whitening on this log or apply a reference's, not both")
    if args.whiten is not None and args.whiten < 0:
        raise VprfuseError(
            f"--whiten: expected a positive dimension (or 0 for the most the log allows), got {args.whiten}"
        )
    if not args.whiten_from:
        return None
    ref = Traverse.load(args.whiten_from)
    if ref.whitening is None:
        raise VprfuseError(f"{args.whiten_from}: has no whitening (extract the reference with --whiten)")
    return ref


def cmd_extract(args: argparse.Namespace) -> int:
    from vprfuse.fusion.app.outputs import check_new_output

    if not args.out and not args.images_out:
        raise VprfuseError("extract: give --out (a traverse file), --images-out (a folder of frames) or both")
    out = Path(args.out) if args.out else None
    if out is not None:
        _check_out_file(out, args.force)
    if args.images_out:
        check_new_output(args.images_out, args.force, what="folder")
        if not _topics(args)["topics"].get("image"):
            raise VprfuseError("--images-out: needs --image-topic (or [topics] image in --config)")
    external = None
    if args.descriptors_from:
        from vprfuse.datasets.external import read_descriptors

        if args.descriptor or args.descriptor_topic:
            raise VprfuseError("--descriptors-from: give one source of descriptors, not also --descriptor/-topic")
        external = read_descriptors(args.descriptors_from)
    elif args.descriptor_name:
        raise VprfuseError("--descriptor-name: only with --descriptors-from")
    whiten_ref = _whitening_source(args)
    if (args.whiten is not None or whiten_ref is not None) and out is None:
        raise VprfuseError("--whiten/--whiten-from: whitened descriptors go to a traverse file; give --out")
    compute = out is not None and external is None
    keep = bool(args.keep_images or args.images_out)
    tr = _read_bag(args.bag, args, keep_images=keep, compute_descriptors=compute)
    if args.images_out:
        from vprfuse.datasets.external import write_frames

        write_frames(tr, args.images_out, replace_existing=args.force)
        print(f"wrote {args.images_out}: {len(tr)} frames (PNG) and frames.csv (index, stamp_ns, file)")
        if out is None:
            return 0
        if not args.keep_images:
            tr = dataclasses.replace(tr, images=None)
    if external is not None:
        from vprfuse.datasets.external import attach_descriptors

        tr = attach_descriptors(tr, external, name=args.descriptor_name)
    if args.whiten is not None or whiten_ref is not None:
        from vprfuse.datasets.whitening import whiten

        tr = whiten(tr, like=whiten_ref, dim=args.whiten or None)
    if args.tolerance:
        tr.metadata["tolerance_m"] = float(args.tolerance)
    tr.save(out)
    d = "none" if tr.descriptors is None else f"{tr.descriptors.shape[1]}-d {tr.metadata.get('descriptor', '')}"
    print(f"wrote {out}: {len(tr)} frames, descriptors {d}, ground truth {'yes' if tr.gt_xyyaw is not None else 'no'}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from vprfuse.integrity.training import train_monitor

    out = Path(args.out)
    _check_out_file(out, args.force)
    pairs = []
    tols = args.tolerance or []
    if tols and len(tols) not in (1, len(args.pair)):
        raise VprfuseError(f"--tolerance: give one value, or one per --pair ({len(args.pair)}), got {len(tols)}")
    for i, (ref, qry) in enumerate(args.pair):
        r = _load_traverse(ref, args, "reference")
        q = _load_traverse(qry, args, "query")
        tol = tols[i if len(tols) > 1 else 0] if tols else q.metadata.get("tolerance_m")
        if not tol:
            raise VprfuseError(f"--tolerance is required for pair {ref} {qry} (the traverses do not record one)")
        pairs.append((r, q, float(tol)))
    monitor, summary = train_monitor(
        pairs, kind=args.kind, layout=args.layout, alpha=args.alpha, epochs=args.epochs, seed=args.seed
    )
    monitor.save(out)
    print(f"wrote {out}: {summary}")
    return 0


def _check_out_bag(args: argparse.Namespace) -> None:
    if args.out_bag:
        from vprfuse.fusion.app.result_bag import check_result_bag_path

        check_result_bag_path(args.out_bag, args.force)


def _write_out_bag(args: argparse.Namespace, obs, estimates) -> None:
    if args.out_bag:
        from vprfuse.fusion.app.result_bag import write_result_bag

        write_result_bag(args.out_bag, obs, estimates, force=args.force)
        print(f"wrote {args.out_bag}: /vprfuse/<policy>/odometry, vpr_fix, path; monitor probability; reference path")


def cmd_smooth(args: argparse.Namespace) -> int:
    from vprfuse.fusion.app.outputs import write_smooth
    from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, run_policy

    _check_out_dir(args)
    _check_out_bag(args)
    _check_policies([args.policy], args.mode)
    obs = _observe(args)
    result = run_policy(obs, args.policy, mode=args.mode)
    write_smooth(args.out, obs, result, force=args.force)
    _write_out_bag(args, obs, {args.policy: result.estimate})
    print(f"{args.policy} ({result.estimate.mode or args.mode}):")
    for k in METRIC_COLUMNS:
        if k in result.metrics:
            print(f"  {k:22s} {result.metrics[k]:.3f}")
    print(f"wrote {args.out}/trajectory.tum, frames.csv, metrics.json, figures/")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from vprfuse.fusion.app.outputs import write_comparison
    from vprfuse.fusion.core.policies import policy_set
    from vprfuse.fusion.evaluation.compare import compare

    if args.policies:
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    else:  # the default set, less what cannot run in this mode
        policies = list(policy_set("compare", args.mode))
    _check_out_dir(args)
    _check_out_bag(args)
    _check_policies(policies, args.mode)
    obs = _observe(args)
    if "oracle" in policies and "oracle" not in obs.verdicts:
        raise VprfuseError(f"{args.query}: policy 'oracle' needs the query's ground truth; extract it with --gt-topic")
    comp = compare(obs, policies, mode=args.mode)
    write_comparison(args.out, comp, force=args.force, extra={"policies": policies, "mode": args.mode})
    _write_out_bag(args, obs, {p: r.estimate for p, r in comp.results.items()})
    print(comp.markdown())
    print(f"\nwrote {args.out}/metrics.json, comparison.csv, trajectories/, figures/")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from vprfuse.fusion.app.outputs import atomic_output_dir, write_json
    from vprfuse.fusion.evaluation import experiments as ex

    if args.out:
        _check_out_dir(args)
    sets = {}
    for i, (ref, qry, tol) in enumerate(args.set):
        try:
            tol_m = float(tol)
        except ValueError:
            raise VprfuseError(f"--set {ref} {qry} {tol}: TOL must be a tolerance in metres") from None
        name = f"set{i + 1}:{Path(qry).stem}"
        sets[name] = ex.ExperimentSet(_load_traverse(ref, args, "reference"), _load_traverse(qry, args, "query"), tol_m)
    gates = _monitors(args)
    methods = gates
    if args.number == 1:
        result = ex.experiment_1(sets, methods, iterations=args.iterations, seed=args.seed)
        tables = {"table_I": ex.exp1_table(result, by="aggregate"), "by_length": ex.exp1_table(result, by="length")}
    else:
        result = ex.experiment_2(sets, methods)
        tables = {
            "tables_II_III": ex.exp2_table(result, which="both", by="aggregate"),
            "by_set": ex.exp2_table(result, which="both", by="set"),
        }
    text = "\n\n".join(f"### {k}\n\n{ex.format_markdown(v)}" for k, v in tables.items())
    print(text)
    if args.out:
        with atomic_output_dir(args.out, force=args.force) as tmp:
            write_json(tmp / "tables.json", tables)
            (tmp / "tables.md").write_text(text + "\n")
        print(f"\nwrote {args.out}/tables.json, tables.md")
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from vprfuse.fusion.core.policies import POLICIES

    width = max(map(len, POLICIES))
    for p in POLICIES.values():
        modes = "/".join(m for m in ("smooth", "causal") if m in p.modes)
        default = " (default in compare)" if "compare" in p.sets else ""
        print(f"{p.name:{width}s}  {p.backend:13s} {modes:13s} {p.description}{default}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from vprfuse.fusion.app.demo import run_demo

    run_demo(args.out, quick=args.quick, seed=args.seed, force=args.force, descriptor=args.descriptor)
    return 0


# ---------------------------------------------------------------------------------------------------------------
def _add_topic_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bag topics (when an input is a bag rather than a .npz traverse)")
    g.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage topic")
    g.add_argument("--odom-topic", help="nav_msgs/Odometry wheel-odometry topic")
    g.add_argument("--gt-topic", help="ground truth: Odometry, PoseStamped, PoseWithCovarianceStamped or NavSatFix")
    g.add_argument("--descriptor-topic", help="precomputed descriptors (std_msgs/Float32MultiArray)")
    g.add_argument("--descriptor", help="image descriptor for image topics: hog (default), sad or cnn (vprfuse[cnn])")
    g.add_argument("--rate", type=float, help="sampling rate in Hz (default 10)")
    g.add_argument("--config", help="TOML file with [topics] image/odom/gt/descriptor and [extract] defaults")


def _add_run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", required=True, help="reference traverse (.npz) or bag")
    p.add_argument("--query", required=True, help="query traverse (.npz) or bag")
    p.add_argument("--monitor", required=True, help="monitor file from 'vprfuse train'")
    p.add_argument(
        "--baseline",
        action="append",
        metavar="NAME=PATH",
        help="extra gate for the svm/np/nr policies, e.g. svm=svm.npz (repeatable)",
    )
    p.add_argument("--tolerance", type=float, help="localization tolerance in m (default: recorded in the traverse)")
    p.add_argument("--mode", choices=("smooth", "causal"), default="smooth", help="batch smoothing or causal")
    p.add_argument("--out", required=True, help="output directory (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory (and --out-bag)")
    p.add_argument("--out-bag", metavar="FILE", help="also write the results as a bag: .bag (ROS1) or .mcap (ROS2)")
    _add_topic_flags(p)


def build_parser() -> argparse.ArgumentParser:
    from vprfuse.fusion.core.policies import policy_set

    parser = argparse.ArgumentParser(
        prog="vprfuse",
        description="Robot localization that trusts VPR only where a learned integrity monitor verifies it.",
    )
    parser.add_argument("--version", action="version", version=f"vprfuse {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("inspect", help="topics, types, counts, rates and duration of a bag")
    p.add_argument("bag", help="ROS1 .bag, ROS2 folder, .db3 or .mcap")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("extract", help="read a bag into a traverse file (descriptors, odometry, ground truth)")
    p.add_argument("bag")
    p.add_argument("--out", help="traverse file to write (.npz)")
    p.add_argument("--keep-images", action="store_true", help="also store the images in the traverse file")
    p.add_argument("--images-out", metavar="DIR", help="write the sampled frames as PNG with frames.csv (stamps, ns)")
    p.add_argument(
        "--descriptors-from",
        metavar="FILE",
        help="descriptors computed elsewhere: .npz/.h5 with stamps_ns and descriptors, or rows in frame order",
    )
    p.add_argument("--descriptor-name", help="name recorded for --descriptors-from (default: the file's, or external)")
    p.add_argument(
        "--whiten",
        type=int,
        nargs="?",
        const=0,
        metavar="DIM",
        help="PCA-whiten the descriptors, fitted on this log (a reference); DIM output length (default: all)",
    )
    p.add_argument("--whiten-from", metavar="REF", help="apply the whitening saved in reference traverse REF (.npz)")
    p.add_argument("--tolerance", type=float, help="record a localization tolerance (m) in the traverse")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_extract)

    p = sub.add_parser("train", help="train an integrity monitor on (reference, query) pairs")
    p.add_argument(
        "--pair",
        nargs=2,
        action="append",
        required=True,
        metavar=("REF", "QRY"),
        help="reference and query traverse (.npz) or bags; repeat to fuse several pairs",
    )
    p.add_argument(
        "--tolerance", type=float, action="append", help="tolerance in m: one for all pairs or one per --pair, in order"
    )
    p.add_argument("--kind", choices=("mlp", "svm", "threshold"), default="mlp")
    p.add_argument("--layout", choices=("192", "48"), default="192", help="MLP input: full 192 or distance-only 48")
    p.add_argument("--alpha", type=float, default=3.0, help="weight of out-of-tolerance samples in the MLP loss")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="monitor file to write (.npz)")
    p.add_argument("--force", action="store_true")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("smooth", help="localize a query against a reference with one policy")
    p.add_argument("--policy", default="gated", help="localization policy (default gated); see 'vprfuse policies'")
    _add_run_flags(p)
    p.set_defaults(func=cmd_smooth)

    p = sub.add_parser("compare", help="run several policies on the same data; table, CSV, JSON and figures")
    p.add_argument(
        "--policies",
        help=f"comma-separated policies (default: {', '.join(policy_set('compare'))}); see 'vprfuse policies'",
    )
    _add_run_flags(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("experiment", help="the paper's Experiment 1 (goal-zone missions) or 2 (HoQ)")
    p.add_argument("number", type=int, choices=(1, 2))
    p.add_argument(
        "--set",
        nargs=3,
        action="append",
        required=True,
        metavar=("REF", "QRY", "TOL"),
        help="a test set: reference, query and tolerance in m (repeatable)",
    )
    p.add_argument("--monitor", required=True)
    p.add_argument("--baseline", action="append", metavar="NAME=PATH")
    p.add_argument("--iterations", type=int, default=50, help="Experiment 1: missions per slice length")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="directory for the tables (JSON, CSV, markdown)")
    p.add_argument("--force", action="store_true")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("policies", help="list the localization policies: back end, modes, what each does")
    p.set_defaults(func=cmd_policies)

    p = sub.add_parser("demo", help="the whole job on embedded synthetic worlds: bags, training, comparison, report")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.add_argument("--quick", action="store_true", help="smaller worlds and fewer epochs (a smoke run)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--descriptor", default="hog", help="image descriptor: hog (default), sad or cnn (vprfuse[cnn])")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (VprfuseError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError) as exc:
        msg = " ".join(str(exc).split())
        print(f"vprfuse: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vprfuse: interrupted; no output was written", file=sys.stderr)
        return 130
    except Exception as exc:  # an internal error: say so plainly, keep the traceback for a bug report
        import traceback

        traceback.print_exc()
        print(
            f"vprfuse: internal error ({type(exc).__name__}); please report it with the traceback above",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
