"""What the commands share: the settings their flags and ``--config`` file give, loading their inputs, checking
their outputs before any work, and the warning and note lines on stderr.

The library is imported inside the functions that use it (here and in every command module): ``--help``, a usage
error and the checks a command makes first then answer before numpy, torch or gtsam load, and a light command
(``inspect``, ``policies``) loads only what it needs.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vprfuse.app.parser import TOLERANCE_RANGE_M
from vprfuse.app.process import EXIT_UNSCORED
from vprfuse.errors import ConfigError, VprfuseError


def check_tolerance(tol: float, where: str) -> float:
    """``tol`` (m) as a float, refused unless a number within :data:`~vprfuse.app.parser.TOLERANCE_RANGE_M`."""
    lo, hi = TOLERANCE_RANGE_M
    if isinstance(tol, bool) or not isinstance(tol, (int, float)):
        raise ConfigError(f"{where}: tolerance {tol!r} is not a number of metres; give --tolerance")
    if not (math.isfinite(tol) and lo <= tol <= hi):
        raise ConfigError(f"{where}: tolerance {tol!r} m is outside {lo:g}..{hi:g} m; give --tolerance")
    return float(tol)


def config_tables(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The ``--config`` file's tables (``{}`` without one), read and checked once per run."""
    if getattr(args, "config_data", None) is None:
        if not getattr(args, "config", None):  # no file: no need to import the settings schema (and numpy)
            args.config_data = {}
            return args.config_data
        from vprfuse.app.configfile import load_config

        args.config_data = load_config(args.config)
    return args.config_data


def topics(args: argparse.Namespace) -> dict[str, Any]:
    """The topics and extraction settings: the ``--config`` file, then the flags."""
    cfg = config_tables(args)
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


def warnings_to_stderr(fn, *args, **kwargs):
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
        ext = topics(args)["extract"]  # odometry enters here too: the same plausibility limits as at extraction
        check_traverse_motion(tr, ext.get("max_speed"), ext.get("max_yaw_rate"))
        return tr
    return load_bag(path, args, role, datum=datum)


def load_pair(ref_path: str, qry_path: str, args: argparse.Namespace):
    """A reference and its query, the query's ground truth in the reference's frame: a query bag's NavSatFix fixes
    become metres about the reference's datum (or ``--datum``), a traverse's are re-expressed about it; a pair whose
    ground truths cannot share a frame is refused."""
    from vprfuse.datasets.gt_frame import datum_of, share_ground_truth_frame
    from vprfuse.errors import DataError

    ref = _load_traverse(ref_path, args, "reference")
    try:
        datum = datum_of(ref) or topics(args)["extract"].get("datum")
    except DataError:  # an unrecorded datum matters only where the query has ground truth: refused below then
        datum = topics(args)["extract"].get("datum")
    qry = _load_traverse(qry_path, args, "query", datum=datum)
    return ref, share_ground_truth_frame(ref, qry)


def load_bag(
    path: str | Path,
    args: argparse.Namespace,
    role: str = "bag",
    keep_images: bool | None = None,
    compute_descriptors: bool = True,
    datum: tuple | None = None,
):
    """Read a bag into a traverse with the topic flags / config; images become descriptors (HOG by default)."""
    from vprfuse.app.inputs import bag_settings, read_bag

    cfg = topics(args)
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
    tr = warnings_to_stderr(read_bag, path, settings, keep_images=keep_images, progress=True)
    if tr.descriptors is not None:
        tr.metadata["descriptor_dim"] = int(tr.descriptors.shape[1])
    return tr


def input_paths(args: argparse.Namespace) -> list[str]:
    """Every input path of the command (never replaced by ``--force``)."""
    keys = ("bag", "reference", "query", "monitor", "config", "descriptors_from", "whiten_from")
    paths = [getattr(args, k, None) for k in keys]
    paths += list(baselines(args).values())
    matches = getattr(args, "matches", None)
    paths += matches if isinstance(matches, list) else [matches]
    for group in (getattr(args, "pair", None) or []) + (getattr(args, "set", None) or []):
        paths += list(group[:2])
    return [str(p) for p in paths if p]


def check_out_file(args: argparse.Namespace, file_format: str) -> Path:
    """Fail before any work when the output file cannot be written (or replaced, with --force)."""
    from vprfuse.app.outputs import check_new_output

    return check_new_output(args.out, args.force, what="file", inputs=input_paths(args), file_format=file_format)


def tolerance(args: argparse.Namespace, *traverses) -> float:
    """The localization tolerance (m): ``--tolerance``, else the first one a traverse records."""
    if getattr(args, "tolerance", None) is not None:
        return float(args.tolerance)
    for tr in traverses:
        tol = tr.metadata.get("tolerance_m")
        if tol:
            return check_tolerance(tol, f"{tr.source}: metadata 'tolerance_m'")
    raise VprfuseError("--tolerance is required (the traverses do not record one), e.g. --tolerance 1.0")


def baselines(args: argparse.Namespace) -> dict[str, str]:
    """The ``--baseline NAME=PATH`` flags, by name."""
    baselines = {}
    for spec in getattr(args, "baseline", None) or []:
        name, sep, path = spec.partition("=")
        if not sep or name not in ("svm", "np", "nr"):
            raise ConfigError(f"--baseline {spec!r}: expected NAME=PATH with NAME one of svm, np, nr")
        baselines[name] = path
    return baselines


def monitors(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--monitor`` file and the ``--baseline`` files, loaded, by gate name."""
    from vprfuse.app.inputs import load_monitors

    return load_monitors(args.monitor, baselines(args))


def check_out_dir(args: argparse.Namespace) -> None:
    """Fail before any expensive work when the output directory cannot be written (or replaced, with --force)."""
    from vprfuse.app.outputs import check_new_output

    check_new_output(args.out, args.force, inputs=input_paths(args))


def check_policies(policies: Sequence[str], mode: str, args: argparse.Namespace, flag: str) -> None:
    """Every name given with ``flag`` known, able to run in ``mode`` and given the baseline monitor it gates on, before
    any work."""
    from vprfuse.fusion.core.policies import get_policy

    given = baselines(args)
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


def check_pair_or_log(args: argparse.Namespace) -> None:
    """Exactly one input: ``--reference`` and ``--query``, or ``--matches``; the log-only flags only with a log."""
    pair = args.reference is not None or args.query is not None
    if args.matches is not None:
        if pair:
            raise ConfigError("give --reference/--query or --matches DIR (a matched log), not both")
        if baselines(args):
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
    """The observations of the matched log ``--matches``, refused where it cannot be scored."""
    from vprfuse.datasets.traverse import path_length_m
    from vprfuse.fusion.core.observe import observe_log
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    log = _read_log(args.matches, args)
    reason = unscorable_reason(path_length_m(log.odom_xyyaw), log.gt_xyyaw is not None)
    if reason and not args.allow_unscored:
        raise VprfuseError(f"{args.matches}: {reason}; pass --allow-unscored to localize it anyway")
    obs = observe_log(log, monitors(args))
    warn_gates(obs)
    return obs


def observations(args: argparse.Namespace):
    """The observations of ``--reference``/``--query`` or ``--matches``, judged by every monitor given."""
    from vprfuse.fusion.core.observe import observe
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    if args.matches is not None:
        return _observe_log(args)
    ref, qry = load_pair(args.reference, args.query, args)
    if ref.gt_xyyaw is None:
        raise VprfuseError(f"{args.reference}: the reference has no ground-truth poses; extract it with --gt-topic")
    tol = tolerance(args, qry, ref)
    gates = monitors(args)
    reason = unscorable_reason(qry.odometer_m, qry.gt_xyyaw is not None)
    if reason and not args.allow_unscored:
        raise VprfuseError(f"{args.query}: {reason}; pass --allow-unscored to localize it anyway")
    allow = getattr(args, "allow_unrecorded_monitor", False)
    standardise = getattr(args, "standardise_candidates", False)
    obs = observe(ref, qry, gates, tol, progress=True, allow_unrecorded=allow, standardise=standardise)
    warn_gates(obs)
    return obs


def warn_gates(obs) -> None:
    """One line per monitor that accepted (almost) none of the log's matches."""
    from vprfuse.integrity.gate_report import empty_gate_lines

    for line in empty_gate_lines(obs.metadata.get("gates", {})):
        warn(line)


def report_unscored(args: argparse.Namespace, reasons: dict[str, str | None]) -> int:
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


def check_out_bag(args: argparse.Namespace) -> None:
    """Fail before any work when ``--out-bag`` is inside ``--out`` or cannot be written (or replaced)."""
    if args.out_bag:
        from vprfuse.app.result_bag import check_result_bag_path
        from vprfuse.fileio import check_writable

        bag, out = Path(os.path.abspath(args.out_bag)), Path(os.path.abspath(args.out))
        if bag == out or out in bag.parents:
            raise ConfigError(
                f"--out-bag {args.out_bag}: is --out or inside it ({args.out}); the bag needs a path of its own"
            )
        check_result_bag_path(args.out_bag, args.force, inputs=input_paths(args))
        try:
            check_writable(args.out_bag)  # its folder, before the work: not a traceback after --out is written
        except ConfigError as exc:
            raise ConfigError(f"--out-bag {str(exc).replace('--out', '--out-bag')}") from None


def write_out_bag(args: argparse.Namespace, obs, estimates) -> None:
    """The results as a bag at ``--out-bag``, where given."""
    if args.out_bag:
        from vprfuse.app.result_bag import write_result_bag

        write_result_bag(args.out_bag, obs, estimates, force=args.force)
        print(f"wrote {args.out_bag}: /vprfuse/<policy>/odometry, vpr_fix, path; monitor probability; reference path")


def localizer_config(args: argparse.Namespace):
    """The localizers' settings: the defaults, under the ``--config`` file's ``[localizer]``, under the flags
    (``--odometry-bias``), each overriding the one before key by key (docs/settings.md)."""
    from vprfuse.fusion.core.settings import config_from_dict, merge_settings

    flags = {"graph": {"odometry_bias": True}} if getattr(args, "odometry_bias", False) else {}
    given = config_tables(args).get("localizer", {})
    return config_from_dict(merge_settings(given, flags), where=getattr(args, "config", None) or "settings")


def note(text: str | None) -> None:
    """``text`` (where given) as one ``vprfuse: note:`` line on stderr."""
    if text:
        print(f"vprfuse: note: {text}", file=sys.stderr)


def warn(warning: str | None) -> None:
    """``warning`` (where given) as one ``vprfuse: warning:`` line on stderr."""
    if warning:
        print(f"vprfuse: warning: {warning}", file=sys.stderr)
