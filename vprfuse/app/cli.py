"""The ``vprfuse`` command line: a thin layer over the library (:mod:`vprfuse`, :mod:`vprfuse.app.demo`).

Exit codes: 0 success; 2 a user error (one line on stderr saying what and how to fix it; checked before any heavy
work where it can be); 3 ``smooth``/``compare`` ran and wrote their outputs but nothing could be scored
(``metrics.json`` field ``not_scored`` and stderr say why; ``--allow-unscored`` makes that 0); 128+n interrupted by
signal n (SIGINT, SIGTERM, SIGHUP: temporaries removed, one line saying what is on disk); 1 an internal error.
Topic names and other defaults may come from a TOML file given with ``--config`` (checked against
:data:`vprfuse.app.configfile.SCHEMA`)::

    [topics]
    image = "/camera/image_raw/compressed"
    odom = "/odometry/wheel"
    gt = "/ground_truth/pose"
    [extract]
    descriptor = "hog"
    rate_hz = 10.0
    max_speed = 5.0          # m/s, odometry steps faster than this are refused
    max_yaw_rate = 6.283     # rad/s
    allow_partial = false    # keep what a damaged bag still holds
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vprfuse import __version__
from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fileio import INTERRUPT_SIGNALS

#: Accepted localization tolerances, metres: from ground-truth accuracy (1 cm) to coarse outdoor VPR (100 m);
#: far larger ones make the VPR fixes uninformative and the factor graph indeterminate.
TOLERANCE_RANGE_M = (0.01, 100.0)
#: Exit code of a run that wrote its outputs but could not be scored.
EXIT_UNSCORED = 3
#: ``vprfuse smooth`` warns when more than this share of a least-squares policy's fixes reject their model.
FIX_MODEL_WARNING_SHARE = 0.1
#: Signals handled like Ctrl-C: temporaries removed, exit code 128 + n.


# ---------------------------------------------------------------------------------------------------------------
# helpers shared by the subcommands
def _number(
    kind: type, lo: float, hi: float, unit: str = "", lo_open: bool = False, hi_open: bool = False
) -> Callable[[str], Any]:
    """An argparse ``type`` accepting a finite ``kind`` in [lo, hi] (open ends with ``lo_open``, ``hi_open``)."""

    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo) or (hi_open and v == hi):
            low = f"greater than {lo:g}" if lo_open else f"at least {lo:g}"
            high = f"below {hi:g}" if hi_open else f"at most {hi:g}"
            raise argparse.ArgumentTypeError(f"expected a number {low} and {high}{unit}, got {text}")
        return v

    return parse


def _limit(unit: str) -> Callable[[str], float]:
    """An argparse ``type`` accepting a positive number, or ``inf`` for no limit."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not v > 0:  # also NaN
            raise argparse.ArgumentTypeError(f"expected a positive number of {unit} (inf: no limit), got {text}")
        return v

    return parse


def _list_of(item: Callable[[str], Any]) -> Callable[[str], tuple]:
    """An argparse ``type`` for a comma-separated list, each value parsed by ``item``."""

    def parse(text: str) -> tuple:
        values = tuple(item(v.strip()) for v in text.split(",") if v.strip())
        if not values:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        return values

    return parse


def _descriptor_name(text: str) -> str:
    """An argparse ``type`` accepting a registered image descriptor name (the ``--config`` file's check)."""
    from vprfuse.app.configfile import descriptor_name

    expected = descriptor_name(text)
    if expected:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return text


def _datum(text: str) -> tuple[float, float, float]:
    """An argparse ``type`` for ``--datum LAT,LON[,ALT]``."""
    from vprfuse.datasets.gt_frame import parse_datum

    try:
        return parse_datum(text, where="")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(": ")) from None


_tolerance_type = _number(float, *TOLERANCE_RANGE_M, " m")
_SEED = _number(int, 0, 2**32 - 1)


def _check_tolerance(tol: float, where: str) -> float:
    lo, hi = TOLERANCE_RANGE_M
    if isinstance(tol, bool) or not isinstance(tol, (int, float)):
        raise ConfigError(f"{where}: tolerance {tol!r} is not a number of metres; give --tolerance")
    if not (math.isfinite(tol) and lo <= tol <= hi):
        raise ConfigError(f"{where}: tolerance {tol!r} m is outside {lo:g}..{hi:g} m; give --tolerance")
    return float(tol)


def _config(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The ``--config`` file's tables (``{}`` without one), read and checked once per run."""
    if getattr(args, "config_data", None) is None:
        if not getattr(args, "config", None):  # no file: no need to import the settings schema (and numpy)
            args.config_data = {}
            return args.config_data
        from vprfuse.app.configfile import load_config

        args.config_data = load_config(args.config)
    return args.config_data


def _topics(args: argparse.Namespace) -> dict[str, Any]:
    """The topics and extraction settings: the ``--config`` file, then the flags."""
    cfg = _config(args)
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
    for key in ("max_speed", "max_yaw_rate"):
        if getattr(args, key, None) is not None:
            ext[key] = getattr(args, key)
    if getattr(args, "allow_partial", False):
        ext["allow_partial"] = True
    if getattr(args, "allow_gaps", False):
        ext["allow_gaps"] = True
    if getattr(args, "datum", None) is not None:
        ext["datum"] = args.datum
    return {"topics": topics, "extract": ext}


def _warnings_to_stderr(fn, *args, **kwargs):
    """Run ``fn``; a bag's warning (a partial read, a count that cannot be checked) becomes one ``vprfuse: warning:``
    line on stderr."""
    import warnings

    from vprfuse.datasets.bags import BagWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BagWarning)
        out = fn(*args, **kwargs)
    for w in caught:
        if issubclass(w.category, BagWarning):
            print(f"vprfuse: warning: {' '.join(str(w.message).split())}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return out


def _load_traverse(path: str, args: argparse.Namespace, role: str, datum: tuple | None = None):
    """A traverse file (.npz) or a bag read with the topic flags/config (a NavSatFix ground truth about ``datum``,
    default ``--datum`` or the bag's first fix)."""
    from vprfuse.app.inputs import input_kind
    from vprfuse.datasets.traverse import Traverse

    if input_kind(path, role) == "traverse":
        from vprfuse.datasets.bags.motion import check_traverse_motion

        tr = Traverse.load(path)
        ext = _topics(args)["extract"]  # odometry enters here too: the same plausibility limits as at extraction
        check_traverse_motion(tr, ext.get("max_speed"), ext.get("max_yaw_rate"))
        return tr
    return _read_bag(path, args, role, datum=datum)


def _load_pair(ref_path: str, qry_path: str, args: argparse.Namespace):
    """A reference and its query, the query's ground truth in the reference's frame: a query bag's NavSatFix fixes
    become metres about the reference's datum (or ``--datum``), a traverse's are re-expressed about it; a pair whose
    ground truths cannot share a frame is refused."""
    from vprfuse.datasets.gt_frame import datum_of, share_ground_truth_frame
    from vprfuse.errors import DataError

    ref = _load_traverse(ref_path, args, "reference")
    try:
        datum = datum_of(ref) or _topics(args)["extract"].get("datum")
    except DataError:  # an unrecorded datum matters only where the query has ground truth: refused below then
        datum = _topics(args)["extract"].get("datum")
    qry = _load_traverse(qry_path, args, "query", datum=datum)
    return ref, share_ground_truth_frame(ref, qry)


def _read_bag(
    path: str | Path,
    args: argparse.Namespace,
    role: str = "bag",
    keep_images: bool | None = None,
    compute_descriptors: bool = True,
    datum: tuple | None = None,
):
    """Read a bag into a traverse with the topic flags / config; images become descriptors (HOG by default)."""
    from vprfuse.app.inputs import bag_settings, read_bag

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
    settings = bag_settings(t, e)
    if datum is not None:
        settings["datum"] = datum
    if not compute_descriptors:
        settings["descriptor"] = None
        keep_images = bool(keep_images) if t.get("image") else keep_images
    # read_bag builds the descriptor (an unknown name or a missing optional package fails) before it opens the bag
    tr = _warnings_to_stderr(read_bag, path, settings, keep_images=keep_images, progress=True)
    if tr.descriptors is not None:
        tr.metadata["descriptor_dim"] = int(tr.descriptors.shape[1])
    return tr


def _inputs(args: argparse.Namespace) -> list[str]:
    """Every input path of the command (never replaced by ``--force``)."""
    keys = ("bag", "reference", "query", "monitor", "config", "descriptors_from", "whiten_from")
    paths = [getattr(args, k, None) for k in keys]
    paths += list(_baselines(args).values())
    matches = getattr(args, "matches", None)
    paths += matches if isinstance(matches, list) else [matches]
    for group in (getattr(args, "pair", None) or []) + (getattr(args, "set", None) or []):
        paths += list(group[:2])
    return [str(p) for p in paths if p]


def _check_out_file(args: argparse.Namespace, file_format: str) -> Path:
    """Fail before any work when the output file cannot be written (or replaced, with --force)."""
    from vprfuse.app.outputs import check_new_output

    return check_new_output(args.out, args.force, what="file", inputs=_inputs(args), file_format=file_format)


def _tolerance(args: argparse.Namespace, *traverses) -> float:
    if getattr(args, "tolerance", None) is not None:
        return float(args.tolerance)
    for tr in traverses:
        tol = tr.metadata.get("tolerance_m")
        if tol:
            return _check_tolerance(tol, f"{tr.source}: metadata 'tolerance_m'")
    raise VprfuseError("--tolerance is required (the traverses do not record one), e.g. --tolerance 1.0")


def _baselines(args: argparse.Namespace) -> dict[str, str]:
    """The ``--baseline NAME=PATH`` flags, by name."""
    baselines = {}
    for spec in getattr(args, "baseline", None) or []:
        name, sep, path = spec.partition("=")
        if not sep or name not in ("svm", "np", "nr"):
            raise ConfigError(f"--baseline {spec!r}: expected NAME=PATH with NAME one of svm, np, nr")
        baselines[name] = path
    return baselines


def _monitors(args: argparse.Namespace) -> dict[str, Any]:
    from vprfuse.app.inputs import load_monitors

    return load_monitors(args.monitor, _baselines(args))


def _check_out_dir(args: argparse.Namespace) -> None:
    """Fail before any expensive work when the output directory cannot be written (or replaced, with --force)."""
    from vprfuse.app.outputs import check_new_output

    check_new_output(args.out, args.force, inputs=_inputs(args))


def _check_policies(policies: Sequence[str], mode: str, args: argparse.Namespace, flag: str) -> None:
    """Every name given with ``flag`` known, able to run in ``mode`` and given the baseline monitor it gates on, before
    any work."""
    from vprfuse.fusion.core.policies import get_policy

    given = _baselines(args)
    for p in policies:
        try:
            policy = get_policy(p)
            policy.run_mode(mode)
        except ConfigError as exc:
            raise ConfigError(f"{flag}: {exc}") from None
        if policy.gate in ("svm", "np", "nr") and policy.gate not in given:
            raise ConfigError(
                f"policy {p!r} gates on the {policy.gate} baseline; give it with --baseline {policy.gate}=FILE"
            )


def _check_pair_or_log(args: argparse.Namespace) -> None:
    """Exactly one input: ``--reference`` and ``--query``, or ``--matches``; the log-only flags only with a log."""
    pair = args.reference is not None or args.query is not None
    if args.matches is not None:
        if pair:
            raise ConfigError("give --reference/--query or --matches DIR (a matched log), not both")
        if _baselines(args):
            raise ConfigError("--baseline: the svm/np/nr baselines need descriptor distances; a matched log has none")
        if args.standardise_candidates:
            raise ConfigError(
                "--standardise-candidates needs descriptor distances; a matched log's candidates are its own"
            )
        return
    if args.reference is None or args.query is None:
        raise ConfigError("give --reference REF and --query QRY, or --matches DIR (a matched log)")
    for flag, value in (("--odometry-noise", args.odometry_noise), ("--window", args.window)):
        if value is not None:
            raise ConfigError(f"{flag} applies to a matched log (--matches DIR)")


def _read_log(path: str, args: argparse.Namespace):
    """The matched log of ``--matches`` with ``--odometry-noise``, ``--window`` and ``--tolerance``."""
    from vprfuse.app.inputs import parse_window, read_log

    return read_log(path, args.odometry_noise, parse_window(args.window), args.tolerance)


def _observe_log(args: argparse.Namespace):
    from vprfuse.datasets.traverse import path_length_m
    from vprfuse.fusion.core.observe import observe_log
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    log = _read_log(args.matches, args)
    reason = unscorable_reason(path_length_m(log.odom_xyyaw), log.gt_xyyaw is not None)
    if reason and not args.allow_unscored:
        raise VprfuseError(f"{args.matches}: {reason}; pass --allow-unscored to localize it anyway")
    obs = observe_log(log, _monitors(args))
    _warn_gates(obs)
    return obs


def _observe(args: argparse.Namespace):
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    if args.matches is not None:
        return _observe_log(args)
    ref, qry = _load_pair(args.reference, args.query, args)
    if ref.gt_xyyaw is None:
        raise VprfuseError(f"{args.reference}: the reference has no ground-truth poses; extract it with --gt-topic")
    tol = _tolerance(args, qry, ref)
    monitors = _monitors(args)
    reason = unscorable_reason(qry.odometer_m, qry.gt_xyyaw is not None)
    if reason and not args.allow_unscored:
        raise VprfuseError(f"{args.query}: {reason}; pass --allow-unscored to localize it anyway")
    allow = getattr(args, "allow_unrecorded_monitor", False)
    standardise = getattr(args, "standardise_candidates", False)
    obs = observe(ref, qry, monitors, tol, progress=True, allow_unrecorded=allow, standardise=standardise)
    _warn_gates(obs)
    return obs


def _warn_gates(obs) -> None:
    """One line per monitor that accepted (almost) none of the log's matches."""
    from vprfuse.integrity.gate_report import empty_gate_lines

    for line in empty_gate_lines(obs.metadata.get("gates", {})):
        _warn(line)


def _report_unscored(args: argparse.Namespace, reasons: dict[str, str | None]) -> int:
    """One stderr line per unscored policy; the exit code (3 when none was scored, unless --allow-unscored)."""
    for policy, why in reasons.items():
        if why:
            print(f"vprfuse: warning: {policy}: not scored: {why}", file=sys.stderr)
    if all(reasons.values()) and not args.allow_unscored:
        print(
            f"vprfuse: nothing could be scored (see 'not_scored' in {args.out}/metrics.json); "
            "pass --allow-unscored to accept such runs (exit 0)",
            file=sys.stderr,
        )
        return EXIT_UNSCORED
    return 0


# ---------------------------------------------------------------------------------------------------------------
# subcommands
def cmd_inspect(args: argparse.Namespace) -> int:
    from vprfuse.datasets.bags import inspect

    info = _warnings_to_stderr(inspect, args.bag, allow_partial=args.allow_partial)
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


def _known_descriptor_length(args: argparse.Namespace, external: Any) -> int | None:
    """The length of the descriptors ``extract`` will write, where it is known before the log is read (None: from a
    descriptor topic, or a model that says only when run)."""
    from vprfuse.app.inputs import bag_settings
    from vprfuse.datasets.descriptors import get_descriptor

    if external is not None:
        return int(external.descriptors.shape[1])
    cfg = _topics(args)
    name = bag_settings(cfg["topics"], cfg["extract"])["descriptor"]
    # a descriptor topic's length is in its messages; building an image descriptor again in read_bag is cheap
    return None if name is None else get_descriptor(name).dim


def _check_whitening_length(args: argparse.Namespace, whiten_ref: Any, length: int | None) -> None:
    """``--whiten DIM`` or ``--whiten-from REF`` against the descriptor length, before the log is read."""
    if length is None:
        return
    if whiten_ref is not None and whiten_ref.whitening.input_dim != length:
        raise VprfuseError(
            f"{args.whiten_from}: its whitening takes descriptors of length {whiten_ref.whitening.input_dim}, but "
            f"this log's are {length} long (extract both with the same descriptor)"
        )
    if args.whiten and args.whiten > length:
        raise VprfuseError(
            f"--whiten: expected at most the descriptor length, {length} (fewer if the log has fewer frames), "
            f"got {args.whiten}"
        )


def cmd_extract(args: argparse.Namespace) -> int:
    if not args.out and not args.images_out:
        raise VprfuseError("extract: give --out (a traverse file), --images-out (a folder of frames) or both")
    from vprfuse.app.outputs import check_new_output

    out = _check_out_file(args, "traverse") if args.out else None
    if args.images_out:
        check_new_output(args.images_out, args.force, inputs=_inputs(args))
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
    if args.whiten or whiten_ref is not None:
        _check_whitening_length(args, whiten_ref, _known_descriptor_length(args, external))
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
    tr.save(out)  # atomic: a pid-named temporary that a later run can sweep, then one rename
    d = "none" if tr.descriptors is None else f"{tr.descriptors.shape[1]}-d {tr.metadata.get('descriptor', '')}"
    print(f"wrote {out}: {len(tr)} frames, descriptors {d}, ground truth {'yes' if tr.gt_xyyaw is not None else 'no'}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from vprfuse.integrity.training import layouts_read, train_monitor, training_set

    out = _check_out_file(args, "monitor")
    if args.matches:
        return _train_on_logs(args, out)
    if not args.pair:
        raise ConfigError("give --pair REF QRY (repeatable) or --matches DIR (a matched log, repeatable)")
    for flag, value in (("--odometry-noise", args.odometry_noise), ("--window", args.window)):
        if value is not None:
            raise ConfigError(f"{flag} applies to matched logs (--matches DIR)")
    tols, envs = args.tolerance or [], args.env or []
    if tols and len(tols) not in (1, len(args.pair)):
        raise ConfigError(f"--tolerance: give one value, or one per --pair ({len(args.pair)}), got {len(tols)}")
    if envs and len(envs) != len(args.pair):
        raise ConfigError(f"--env: give one environment per --pair ({len(args.pair)}), got {len(envs)}")
    auto_only = (args.target_precision, args.min_inlier_share, args.no_self_calibration or None)
    if args.kind != "mlp" and (args.preset != "auto" or any(v is not None for v in auto_only)):
        raise ConfigError(
            f"--preset, --target-precision, --min-inlier-share and --no-self-calibration apply to --kind mlp, "
            f"not {args.kind}"
        )
    if args.preset == "paper" and args.no_self_calibration:
        raise ConfigError("--no-self-calibration: the paper preset never self-calibrates; drop the flag")
    layouts, alphas, epochs = args.layout, args.alpha, args.epochs
    needed = layouts_read(args.kind, args.preset, layouts, None)  # an unknown layout is refused before any loading
    pairs = []
    for i, (ref, qry) in enumerate(args.pair):
        r, q = _load_pair(ref, qry, args)
        tol = tols[i if len(tols) > 1 else 0] if tols else q.metadata.get("tolerance_m")
        if not tol:
            raise ConfigError(f"--tolerance is required for pair {ref} {qry} (the traverses do not record one)")
        pairs.append((r, q, _check_tolerance(tol, f"{qry}: metadata 'tolerance_m'")))
    ts = training_set(pairs, envs or None, needed, progress=True)
    monitor, report = train_monitor(
        ts,
        kind=args.kind,
        preset=args.preset,
        layout=layouts,
        alpha=alphas,
        epochs=epochs,
        target_precision=args.target_precision,
        min_inlier_share=args.min_inlier_share,
        calibration=args.calibration,
        seed=args.seed,
        self_calibrate=False if args.no_self_calibration else None,
    )
    out.parent.mkdir(parents=True, exist_ok=True)  # Monitor.save writes only into an existing folder
    monitor.save(out)  # atomic: a pid-named temporary that a later run can sweep, then one rename
    print(report)
    _warn(report.low_recall_warning())
    print(f"wrote {out}")
    return 0


def _train_on_logs(args: argparse.Namespace, out: Path) -> int:
    """``vprfuse train --matches DIR ...``: the score-only MLP monitor (vprfuse.integrity.log_training)."""
    from vprfuse.app.inputs import parse_window, read_log
    from vprfuse.integrity.log_training import train_log_monitor

    if args.pair:
        raise ConfigError("give --pair or --matches, not both (a monitor verifies one kind of input)")
    if args.kind != "mlp" or args.preset != "auto":
        raise ConfigError("--matches trains --kind mlp with --preset auto (svm and thresholds need descriptors)")
    n = len(args.matches)
    tols, envs = args.tolerance or [], args.env or []
    if tols and len(tols) not in (1, n):
        raise ConfigError(f"--tolerance: give one value, or one per --matches ({n}), got {len(tols)}")
    if envs and len(envs) != n:
        raise ConfigError(f"--env: give one environment per --matches ({n}), got {len(envs)}")
    window = parse_window(args.window)
    logs = [
        read_log(path, args.odometry_noise, window, (tols[i if len(tols) > 1 else 0] if tols else None))
        for i, path in enumerate(args.matches)
    ]
    monitor, report = train_log_monitor(
        logs,
        environments=envs or None,
        layout=args.layout,
        alpha=args.alpha,
        epochs=args.epochs,
        target_precision=args.target_precision,
        min_inlier_share=args.min_inlier_share,
        calibration=args.calibration,
        seed=args.seed,
        progress=True,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    monitor.save(out)
    print(report)
    print(f"wrote {out}")
    return 0


def _check_out_bag(args: argparse.Namespace) -> None:
    if args.out_bag:
        from vprfuse.app.result_bag import check_result_bag_path
        from vprfuse.fileio import check_writable

        bag, out = Path(os.path.abspath(args.out_bag)), Path(os.path.abspath(args.out))
        if bag == out or out in bag.parents:
            raise ConfigError(
                f"--out-bag {args.out_bag}: is --out or inside it ({args.out}); the bag needs a path of its own"
            )
        check_result_bag_path(args.out_bag, args.force, inputs=_inputs(args))
        try:
            check_writable(args.out_bag)  # its folder, before the work: not a traceback after --out is written
        except ConfigError as exc:
            raise ConfigError(f"--out-bag {str(exc).replace('--out', '--out-bag')}") from None


def _write_out_bag(args: argparse.Namespace, obs, estimates) -> None:
    if args.out_bag:
        from vprfuse.app.result_bag import write_result_bag

        write_result_bag(args.out_bag, obs, estimates, force=args.force)
        print(f"wrote {args.out_bag}: /vprfuse/<policy>/odometry, vpr_fix, path; monitor probability; reference path")


def _localizer_config(args: argparse.Namespace):
    """The localizers' settings: the defaults, under the ``--config`` file's ``[localizer]``, under the flags
    (``--odometry-bias``), each overriding the one before key by key (docs/settings.md)."""
    from vprfuse.fusion.core.settings import config_from_dict, merge_settings

    flags = {"graph": {"odometry_bias": True}} if getattr(args, "odometry_bias", False) else {}
    given = _config(args).get("localizer", {})
    return config_from_dict(merge_settings(given, flags), where=getattr(args, "config", None) or "settings")


def cmd_config(args: argparse.Namespace) -> int:
    from vprfuse.app.settings_doc import settings_document

    print(settings_document(_localizer_config(args), source=args.config), end="")
    return 0


def cmd_smooth(args: argparse.Namespace) -> int:
    from vprfuse.app.outputs import write_smooth
    from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS, run_policy

    _check_pair_or_log(args)
    _check_out_dir(args)
    _check_out_bag(args)
    _check_policies([args.policy], args.mode, args, "--policy")
    from vprfuse.app.policy_choice import check_monitor_given

    check_monitor_given([args.policy], args.monitor is not None, "--policy")
    obs = _observe(args)
    config = _localizer_config(args)
    result = run_policy(obs, args.policy, mode=args.mode, config=config, all_frames=args.score_all_frames)
    write_smooth(args.out, obs, result, force=args.force, localizer=config)
    _write_out_bag(args, obs, {args.policy: result.estimate})
    print(f"{args.policy} ({result.estimate.mode or args.mode}):")
    for k in METRIC_COLUMNS:
        if k in result.metrics:
            print(f"  {k:22s} {result.metrics[k]:.3f}")
    print(f"wrote {args.out}/trajectory.tum, ground_truth.tum, frames.csv, metrics.json, figures/")
    _warn_fix_model(args.policy, result.estimate)
    return _report_unscored(args, {args.policy: result.not_scored})


def _warn_fix_model(policy: str, est) -> None:
    """One warning line where a least-squares policy's fixes reject its Gaussian model (its answer may be far off)."""
    from vprfuse.fusion.core.policies import get_policy

    share = est.info.get("fixes_outside_bound")
    if get_policy(policy).gaussian_fixes and share is not None and share > FIX_MODEL_WARNING_SHARE:
        print(
            f"vprfuse: warning: {policy}: {share:.0%} of its fixes lie outside their noise's 99 % region at the "
            "estimate (about 1 % where its Gaussian model fits); the answer may be far off: a robust or topometric "
            "policy copes with wrong fixes",
            file=sys.stderr,
        )


def cmd_compare(args: argparse.Namespace) -> int:
    from vprfuse.app import policy_choice
    from vprfuse.app.outputs import write_comparison
    from vprfuse.fusion.evaluation.compare import compare_pair

    if args.policies:
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    else:  # the default set, less what cannot run in this mode or without a monitor
        policies, note = policy_choice.default_policies(args.mode, args.monitor is not None)
        _note(note)
    _check_pair_or_log(args)
    _check_out_dir(args)
    _check_out_bag(args)
    _check_policies(policies, args.mode, args, "--policies")
    policy_choice.check_monitor_given(policies, args.monitor is not None, "--policies")
    if args.matches is not None:
        return _compare_log(args, policies)
    ref, qry = _load_pair(args.reference, args.query, args)
    policies, note = policy_choice.adapt_to_query(policies, qry.gt_xyyaw is not None, bool(args.policies), args.query)
    _note(note)
    tolerance = _tolerance(args, qry, ref)
    allow = args.allow_unrecorded_monitor
    config = _localizer_config(args)
    comp = compare_pair(
        ref,
        qry,
        _monitors(args),
        tolerance,
        policies,
        modes=(args.mode,),
        progress=True,
        allow_unrecorded=allow,
        standardise=args.standardise_candidates,
        config=config,
        all_frames=args.score_all_frames,
    )[args.mode]
    extra = {"policies": policies, "mode": args.mode, "odometry_bias": config.graph.odometry_bias}
    extra["score_all_frames"] = args.score_all_frames
    write_comparison(args.out, comp, force=args.force, extra=extra, localizer=config)
    _warn_gates(comp.obs)
    _write_out_bag(args, comp.obs, {p: r.estimate for p, r in comp.results.items()})
    print(comp.markdown())
    print(f"\nwrote {args.out}/metrics.json, comparison.csv, frames.csv, ground_truth.tum, trajectories/, figures/")
    return _report_unscored(args, {p: r.not_scored for p, r in comp.results.items()})


def _compare_log(args: argparse.Namespace, policies: list[str]) -> int:
    """``vprfuse compare --matches DIR``: the same comparison on a matched log's observations."""
    from vprfuse.app import policy_choice
    from vprfuse.app.outputs import write_comparison
    from vprfuse.fusion.evaluation.compare import compare

    obs = _observe(args)
    policies, note = policy_choice.adapt_to_query(policies, obs.gt_xyyaw is not None, bool(args.policies), args.matches)
    _note(note)
    config = _localizer_config(args)
    comp = compare(obs, policies, mode=args.mode, config=config, progress=True, all_frames=args.score_all_frames)
    extra = {"policies": policies, "mode": args.mode, "odometry_bias": config.graph.odometry_bias}
    extra |= {"score_all_frames": args.score_all_frames, "matched_log": args.matches, "window": args.window}
    write_comparison(args.out, comp, force=args.force, extra=extra, localizer=config)
    _write_out_bag(args, comp.obs, {p: r.estimate for p, r in comp.results.items()})
    print(comp.markdown())
    print(f"\nwrote {args.out}/metrics.json, comparison.csv, frames.csv, ground_truth.tum, trajectories/, figures/")
    return _report_unscored(args, {p: r.not_scored for p, r in comp.results.items()})


def _note(note: str | None) -> None:
    if note:
        print(f"vprfuse: note: {note}", file=sys.stderr)


def _warn(warning: str | None) -> None:
    if warning:
        print(f"vprfuse: warning: {warning}", file=sys.stderr)


def cmd_experiment(args: argparse.Namespace) -> int:
    from vprfuse.app.outputs import atomic_output_dir, write_json
    from vprfuse.fusion.evaluation import experiments as ex
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    if args.out:
        _check_out_dir(args)
    sets = {}
    for i, (ref, qry, tol) in enumerate(args.set):
        try:
            tol_m = _tolerance_type(tol)
        except argparse.ArgumentTypeError as exc:
            raise VprfuseError(f"--set {ref} {qry} {tol}: TOL must be a tolerance in metres ({exc})") from None
        name = f"set{i + 1}:{Path(qry).stem}"
        reference, query = _load_pair(ref, qry, args)
        reason = unscorable_reason(query.odometer_m, query.gt_xyyaw is not None)
        if reason:  # the experiments score every query against its ground truth
            raise VprfuseError(f"--set {ref} {qry} {tol}: {reason}")
        sets[name] = ex.ExperimentSet(reference, query, tol_m)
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
    if args.out:  # written before printing, so that a closed stdout cannot cost the tables
        with atomic_output_dir(args.out, force=args.force, inputs=_inputs(args)) as tmp:
            write_json(tmp / "tables.json", tables)
            (tmp / "tables.md").write_text(text + "\n")
    print(text)
    if args.out:
        print(f"\nwrote {args.out}/tables.json, tables.md")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from vprfuse.app.manifest import load_manifest
    from vprfuse.app.sweep import sweep

    manifest = load_manifest(args.manifest)  # every problem before any work
    try:
        rows = sweep(manifest, args.out, args.scheduler, args.workers, resume=args.resume, force=args.force)
    except KeyboardInterrupt as exc:
        pairs = Path(args.out) / "pairs"
        state = (
            f"finished pairs are kept in {pairs}; rerun with --resume"
            if pairs.is_dir() and any(pairs.iterdir())
            else "no pair had finished"
        )
        return _report_interrupt(getattr(exc, "signum", signal.SIGINT), state)
    failed = sorted({r["pair"] for r in rows if r["status"] == "error"})
    n = len({r["pair"] for r in rows})
    print(f"{n - len(failed)} of {n} pairs ok; wrote {args.out}/results.csv, summary.md, heatmap.png, pairs/")
    for name in failed:
        print(f"  failed: {name}: {next(r['error'] for r in rows if r['pair'] == name)}", file=sys.stderr)
    return 4 if failed else 0


def cmd_policies(args: argparse.Namespace) -> int:
    from vprfuse.fusion.core.policies import POLICIES

    width = max(map(len, POLICIES))
    for p in POLICIES.values():
        modes = "/".join(m for m in ("smooth", "causal") if m in p.modes)
        default = " (default in compare)" if "compare" in p.sets else ""
        print(f"{p.name:{width}s}  {p.backend:13s} {modes:13s} {p.description}{default}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from vprfuse.app.demo import run_demo

    run_demo(
        args.out,
        quick=args.quick,
        seed=args.seed,
        force=args.force,
        descriptor=args.descriptor,
        select_monitor=True if args.select_monitor else None,
    )
    return 0


# ---------------------------------------------------------------------------------------------------------------
def _add_topic_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bag topics (when an input is a bag rather than a .npz traverse)")
    g.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage topic")
    g.add_argument("--odom-topic", help="nav_msgs/Odometry wheel-odometry topic")
    g.add_argument("--gt-topic", help="ground truth: Odometry, PoseStamped, PoseWithCovarianceStamped or NavSatFix")
    g.add_argument("--descriptor-topic", help="precomputed descriptors (std_msgs/Float32MultiArray)")
    g.add_argument(
        "--datum",
        type=_datum,
        metavar="LAT,LON[,ALT]",
        help="NavSatFix ground truth becomes metres about this point (default: the reference's first fix, which "
        "its query then shares)",
    )
    g.add_argument(
        "--descriptor",
        type=_descriptor_name,
        help="image descriptor for image topics: hog (default), sad or cnn (vprfuse[cnn])",
    )
    rate = _number(float, 0.0, 1000.0, " Hz", lo_open=True)
    g.add_argument("--rate", type=rate, help="sampling rate in Hz (default 10)")
    g.add_argument("--config", help="TOML file with [topics] image/odom/gt/descriptor and [extract] defaults")
    g.add_argument(
        "--allow-partial",
        action="store_true",
        help="read what a damaged bag still holds (says so on stderr and in the traverse) instead of refusing it",
    )
    g.add_argument(
        "--allow-gaps",
        action="store_true",
        help="leave out (and count) frames with no odometry or ground truth within 0.5 s instead of refusing the bag",
    )
    g.add_argument(
        "--max-speed",
        type=_limit("m/s"),
        metavar="M/S",
        help="refuse odometry steps faster than this (default 5; inf: no limit)",
    )
    g.add_argument(
        "--max-yaw-rate",
        type=_limit("rad/s"),
        metavar="RAD/S",
        help="refuse odometry turning faster than this (default 6.28, one turn a second; inf: no limit)",
    )


def _add_log_flags(p: argparse.ArgumentParser) -> None:
    """The flags that read a matched log: odometry noise and a time window."""
    p.add_argument(
        "--odometry-noise",
        choices=("rate", "per_sample"),
        help="matched log: read the odometry's velocity variances per second (rate) or per sample, instead of as "
        "its matched_log.json says",
    )
    p.add_argument(
        "--window",
        metavar="START:END",
        help="matched log: only the query frames with START <= t < END (s; either side may be empty)",
    )


def _add_run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", help="reference traverse (.npz) or bag (with --query; or give --matches)")
    p.add_argument("--query", help="query traverse (.npz) or bag")
    p.add_argument(
        "--matches",
        metavar="DIR",
        help="a matched log (place matches and odometry from another front end, docs/matched_logs.md) in place "
        "of --reference/--query",
    )
    _add_log_flags(p)
    p.add_argument(
        "--monitor", help="monitor file from 'vprfuse train' (needed by the policies that read it: gated, soft, ...)"
    )
    p.add_argument(
        "--baseline",
        action="append",
        metavar="NAME=PATH",
        help="extra gate for the svm/np/nr policies, e.g. svm=svm.npz (repeatable)",
    )
    p.add_argument(
        "--tolerance", type=_tolerance_type, help="localization tolerance in m (default: recorded in the traverse)"
    )
    p.add_argument("--mode", choices=("smooth", "causal"), default="smooth", help="batch smoothing or causal")
    p.add_argument("--out", required=True, help="output directory (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory that vprfuse wrote")
    p.add_argument("--out-bag", metavar="FILE", help="also write the results as a bag: .bag (ROS1) or .mcap (ROS2)")
    p.add_argument(
        "--allow-unscored",
        action="store_true",
        help="accept a query that cannot be scored (no ground truth, too short, nothing localized): exit 0",
    )
    p.add_argument(
        "--allow-unrecorded-monitor",
        action="store_true",
        help="accept a monitor file without a record of the descriptor it was trained on",
    )
    p.add_argument(
        "--odometry-bias",
        action="store_true",
        help="causal graph policies: all estimate the odometry's scale and heading-rate bias, not only topo+graph "
        "(docs/uncertainty.md)",
    )
    p.add_argument(
        "--standardise-candidates",
        action="store_true",
        help="topo policies: rank each frame's candidate references by distance standardised per reference over "
        "the earlier frames (docs/topometric.md)",
    )
    p.add_argument(
        "--score-all-frames",
        action="store_true",
        help="score every frame (APE as evo's on ground_truth.tum) instead of from the first HoQ decision after "
        "~10 m, the paper's window",
    )
    _add_topic_flags(p)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="vprfuse",
        description="Robot localization that trusts VPR only where a learned integrity monitor verifies it.",
    )
    parser.add_argument("--version", action="version", version=f"vprfuse {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("inspect", help="topics, types, counts, rates and duration of a bag")
    p.add_argument("bag", help="ROS1 .bag, ROS2 folder, .db3 or .mcap")
    p.add_argument("--allow-partial", action="store_true", help="summarise what a damaged bag still holds")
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
    p.add_argument("--tolerance", type=_tolerance_type, help="record a localization tolerance (m) in the traverse")
    p.add_argument("--force", action="store_true", help="replace an existing traverse file that vprfuse wrote")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_extract)

    p = sub.add_parser("train", help="train an integrity monitor on (reference, query) pairs")
    p.add_argument(
        "--pair",
        nargs=2,
        action="append",
        metavar=("REF", "QRY"),
        help="reference and query traverse (.npz) or bags; repeat to fuse several pairs",
    )
    p.add_argument(
        "--matches",
        action="append",
        metavar="DIR",
        help="a matched log (docs/matched_logs.md) in place of --pair: the score-only monitor; repeatable",
    )
    _add_log_flags(p)
    p.add_argument(
        "--tolerance",
        type=_tolerance_type,
        action="append",
        help="tolerance in m: one for all pairs or one per --pair, in order",
    )
    p.add_argument(
        "--env",
        action="append",
        metavar="NAME",
        help="environment of each --pair, in order: model selection then holds out one environment at a time",
    )
    p.add_argument("--kind", choices=("mlp", "svm", "threshold"), default="mlp")
    p.add_argument(
        "--preset",
        choices=("auto", "paper"),
        default="auto",
        help="auto (default): choose layout, alpha and epochs by held-out validation, calibrate, set the threshold "
        "for --target-precision; paper: the paper's exact MLP (192 features, alpha 3, 50 epochs, threshold 0.5)",
    )
    p.add_argument(
        "--layout",
        type=_list_of(str),
        help="MLP input layout(s) to consider, comma-separated: 192, 48, 48+odo, odo; with --matches scores, "
        "scores+odo (default: all with auto)",
    )
    p.add_argument(
        "--alpha",
        type=_list_of(_number(float, 0.0, 1000.0, lo_open=True)),
        help="weight(s) of out-of-tolerance samples in the MLP loss, comma-separated",
    )
    p.add_argument(
        "--epochs", type=_list_of(_number(int, 1, 100_000)), help="training epochs to consider, comma-separated"
    )
    p.add_argument(
        "--target-precision",
        type=_number(float, 0.0, 1.0, lo_open=True, hi_open=True),
        help="auto: precision of accepted matches the threshold must reach on held-out data (default 0.95)",
    )
    p.add_argument(
        "--min-inlier-share",
        type=_number(float, 0.0, 1.0, lo_open=True),
        help="auto: keep the target precision on worlds where as few as this share of VPR matches is in tolerance "
        "(default 0.25)",
    )
    p.add_argument("--calibration", choices=("platt", "isotonic"), default="platt", help="auto: calibration map")
    p.add_argument(
        "--no-self-calibration",
        action="store_true",
        help="auto: judge every log by the trained threshold alone, not by one re-fitted on the log's own scores",
    )
    p.add_argument("--seed", type=_SEED, default=0)
    p.add_argument("--out", required=True, help="monitor file to write (.npz)")
    p.add_argument("--force", action="store_true", help="replace an existing monitor file that vprfuse wrote")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("smooth", help="localize a query against a reference with one policy")
    p.add_argument("--policy", default="gated", help="localization policy (default gated); see 'vprfuse policies'")
    _add_run_flags(p)
    p.set_defaults(func=cmd_smooth)

    p = sub.add_parser(
        "compare",
        help="run several policies on the same data; table, CSV, JSON and figures",
        formatter_class=_LazyHelpFormatter,
    )
    p.add_argument(
        "--policies",
        help=f"comma-separated policies (default: {_DEFAULT_COMPARE}); see 'vprfuse policies'",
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
    p.add_argument(
        "--iterations", type=_number(int, 1, 100_000), default=50, help="Experiment 1: missions per slice length"
    )
    p.add_argument("--seed", type=_SEED, default=0)
    p.add_argument("--out", help="directory for the tables (JSON, CSV, markdown)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory that vprfuse wrote")
    _add_topic_flags(p)
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser(
        "sweep",
        help="many (reference, query) pairs x policies x modes on Dask; one results table (exit 4: some pairs failed)",
    )
    p.add_argument("manifest", help="TOML manifest: policies, modes, monitor, [topics], [[pairs]] (docs/scaling.md)")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep folder: results.csv, summary.md, pairs/, ...")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: an embedded cluster)")
    p.add_argument("--workers", type=int, metavar="N", help="processes of the embedded cluster (default: one per core)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="keep the pairs already done with the same inputs")
    again.add_argument("--force", action="store_true", help="recompute every pair of an earlier sweep in DIR")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("policies", help="list the localization policies: back end, modes, what each does")
    p.set_defaults(func=cmd_policies)

    p = sub.add_parser("config", help="print every localizer setting with its default and meaning, as TOML")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--defaults", action="store_true", help="the defaults (docs/settings.md)")
    which.add_argument("--config", metavar="FILE", help="a --config file's [localizer] settings over the defaults")
    p.set_defaults(func=cmd_config)

    p = sub.add_parser("demo", help="the whole job on embedded synthetic worlds: bags, training, comparison, report")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.add_argument("--quick", action="store_true", help="smaller worlds and fewer epochs (a smoke run)")
    p.add_argument("--seed", type=_SEED, default=0)
    p.add_argument(
        "--descriptor",
        type=_descriptor_name,
        default="hog",
        help="image descriptor: hog (default), sad or cnn (vprfuse[cnn])",
    )
    p.add_argument(
        "--select-monitor",
        action="store_true",
        help="choose the MLP's layout, alpha and epochs by held-out validation again (slow; by default the demo "
        "trains the configuration that selection chose on these worlds)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output directory that vprfuse wrote")
    p.set_defaults(func=cmd_demo)

    from vprfuse.app.import_cmd import add_import_parser

    add_import_parser(sub)
    return parser


#: Stands in a help text for the default compare policies, filled in only when the help is printed.
_DEFAULT_COMPARE = "<default compare policies>"


class _LazyHelpFormatter(argparse.HelpFormatter):
    """Fills in :data:`_DEFAULT_COMPARE` when a help text is printed: the policy registry imports numpy and the
    localizers, which ``--help`` and a usage error should not wait for."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = super()._get_help_string(action)
        if text and _DEFAULT_COMPARE in text:
            from vprfuse.fusion.core.policies import policy_set

            text = text.replace(_DEFAULT_COMPARE, ", ".join(policy_set("compare")))
        return text


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, ``vprfuse: error: ...; see 'vprfuse COMMAND --help'``, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"vprfuse: error: {' '.join(message.split())}; see '{self.prog} --help'\n")


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP arrived: unwinds like Ctrl-C so that every temporary is removed."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


class _PipeGuard:
    """A stdout/stderr that treats a closed reader (``| head``) as the end of output rather than an error."""

    def __init__(self, stream: Any):
        self._stream = stream
        self.closed_reader = False

    def _closed(self) -> None:
        self.closed_reader = True
        try:  # later writes, and the interpreter's last flush, go nowhere instead of failing
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):
            pass

    def write(self, text: str) -> int:
        if not self.closed_reader:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._closed()
        return len(text)

    def flush(self) -> None:
        if not self.closed_reader:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._closed()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _interrupted(signum: int, outputs: Sequence[str | None], mark: int) -> int:
    """Remove what is left of this run's temporaries; say truthfully what is on disk; exit code 128+n.

    ``outputs``: the run's output paths (``--out``, ``--out-bag``); each is reported, as each is committed alone.
    """
    from vprfuse import fileio

    states = []
    for out in (o for o in outputs if o):
        if fileio.committed(out, since=mark):
            states.append(f"{out} holds the complete new output")
        elif os.path.lexists(out):
            states.append(f"{out} was left as it was")
        else:
            states.append(f"{out} was not written")
    return _report_interrupt(signum, "; ".join(states) or "no output was written")


def _report_interrupt(signum: int, state: str) -> int:
    """Remove what is left of this run's temporaries, say ``state`` (what is on disk) in one line; 128+n."""
    from vprfuse import fileio

    fileio.cleanup()
    print(f"vprfuse: interrupted by {signal.Signals(signum).name}; {state}; temporary files removed", file=sys.stderr)
    return 128 + signum


def main(argv: Sequence[str] | None = None) -> int:
    from vprfuse.fileio import commit_mark, set_command

    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (None if s is None else _PipeGuard(s) for s in streams)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(_joined_datum(sys.argv[1:] if argv is None else list(argv)))
        except SystemExit as exc:  # --help, --version, or a usage error already reported in one line
            return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 2
        if getattr(args, "func", None) is None:
            parser.print_help()
            return 0
        mark = commit_mark()
        set_command(args.command)
        handlers = {}
        if threading.current_thread() is threading.main_thread():
            for s in INTERRUPT_SIGNALS:
                handlers[s] = signal.signal(s, _on_signal)
        try:
            return _run(args)
        except KeyboardInterrupt as exc:
            for s in handlers:  # a second Ctrl-C must not cut the clean-up short
                signal.signal(s, signal.SIG_IGN)
            outputs = (getattr(args, "out", None), getattr(args, "out_bag", None))
            return _interrupted(getattr(exc, "signum", signal.SIGINT), outputs, mark)
        finally:
            # as the program (argv from the command line) the outputs are complete and only the exit is left: a
            # signal now must not end the process with 128+n and no line, so it is ignored; blocked meanwhile, so
            # that none lands half-way through the swap of handlers
            blocked = signal.pthread_sigmask(signal.SIG_BLOCK, list(handlers)) if handlers else None
            for s, h in handlers.items():
                signal.signal(s, signal.SIG_IGN if argv is None else signal.SIG_DFL if h is None else h)
            if blocked is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    finally:
        set_command(None)
        if sys.stdout is not None:  # flushed while guarded: a reader that left after the last write is no error
            sys.stdout.flush()
        sys.stdout, sys.stderr = streams


def _joined_datum(argv: list[str]) -> list[str]:
    """``--datum -27.4,153.0`` as ``--datum=-27.4,153.0``: argparse takes a southern latitude for a flag."""
    out = []
    i = 0
    while i < len(argv):
        if argv[i] == "--datum" and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1][1:2].isdigit():
            out.append(f"--datum={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _run(args: argparse.Namespace) -> int:
    try:
        _config(args)  # a mistake in the --config file is reported before any work
        return int(args.func(args) or 0)
    except (VprfuseError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError) as exc:
        msg = " ".join(str(exc).split())
        print(f"vprfuse: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        raise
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
