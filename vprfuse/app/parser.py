"""The ``vprfuse`` argument parser: every command's flags and the argument types they share.

Building the parser and answering ``--help`` or a usage error import no numerical library: a command's module
(:mod:`vprfuse.app.commands`) is imported only when that command runs (:class:`_Command`), and a help text that names
a library default fills it in only when printed. Topic names and other defaults may come from a TOML file given with
``--config`` (checked against :data:`vprfuse.app.configfile.SCHEMA`; the ``[localizer]`` tables are in
docs/settings.md)::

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
import importlib
import math
from collections.abc import Callable
from typing import Any

from vprfuse import __version__
from vprfuse.app.commands.import_cmd import add_import_parser
from vprfuse.errors import ConfigError

__all__ = ["TOLERANCE_RANGE_M", "build_parser", "joined_datum", "tolerance_type"]

#: Accepted localization tolerances, metres: from ground-truth accuracy (1 cm) to coarse outdoor VPR (100 m);
#: far larger ones make the VPR fixes uninformative and the factor graph indeterminate.
TOLERANCE_RANGE_M = (0.01, 100.0)


# ---------------------------------------------------------------------------------------------------------------
# argument types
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


def _descriptor_type(text: str) -> str:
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


#: ``--tolerance``: metres within :data:`TOLERANCE_RANGE_M`.
tolerance_type = _number(float, *TOLERANCE_RANGE_M, " m")
#: ``--seed``: a NumPy seed.
_SEED = _number(int, 0, 2**32 - 1)


class _Command:
    """A command's function, ``vprfuse.app.commands.<module>.<name>``, imported when the command runs."""

    def __init__(self, module: str, name: str | None = None):
        self.module = f"vprfuse.app.commands.{module}"
        self.name = name or f"cmd_{module}"

    def __call__(self, args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(self.module), self.name)(args)

    def __repr__(self) -> str:
        return f"{self.module}.{self.name}"


# ---------------------------------------------------------------------------------------------------------------
# flags shared by several commands, and the parser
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
        type=_descriptor_type,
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
        "--tolerance", type=tolerance_type, help="localization tolerance in m (default: recorded in the traverse)"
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
    p.set_defaults(func=_Command("inspect"))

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
    p.add_argument("--tolerance", type=tolerance_type, help="record a localization tolerance (m) in the traverse")
    p.add_argument("--force", action="store_true", help="replace an existing traverse file that vprfuse wrote")
    _add_topic_flags(p)
    p.set_defaults(func=_Command("extract"))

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
        type=tolerance_type,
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
    p.set_defaults(func=_Command("train"))

    p = sub.add_parser("smooth", help="localize a query against a reference with one policy")
    p.add_argument("--policy", default="gated", help="localization policy (default gated); see 'vprfuse policies'")
    _add_run_flags(p)
    p.set_defaults(func=_Command("smooth"))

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
    p.set_defaults(func=_Command("compare"))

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
    p.set_defaults(func=_Command("experiment"))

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
    p.set_defaults(func=_Command("sweep"))

    p = sub.add_parser("policies", help="list the localization policies: back end, modes, what each does")
    p.set_defaults(func=_Command("policies"))

    p = sub.add_parser("config", help="print every localizer setting with its default and meaning, as TOML")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--defaults", action="store_true", help="the defaults (docs/settings.md)")
    which.add_argument("--config", metavar="FILE", help="a --config file's [localizer] settings over the defaults")
    p.set_defaults(func=_Command("config"))

    p = sub.add_parser("demo", help="the whole job on embedded synthetic worlds: bags, training, comparison, report")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.add_argument("--quick", action="store_true", help="smaller worlds and fewer epochs (a smoke run)")
    p.add_argument("--seed", type=_SEED, default=0)
    p.add_argument(
        "--descriptor",
        type=_descriptor_type,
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
    p.set_defaults(func=_Command("demo"))

    add_import_parser(sub)  # the importers' own sub-commands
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


def joined_datum(argv: list[str]) -> list[str]:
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
