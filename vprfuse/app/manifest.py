"""The manifest of ``vprfuse sweep``: which (reference, query) pairs to run with which policies, modes and settings.

A TOML file; paths are relative to the file::

    policies = ["ungated", "gated", "soft", "robust:cauchy", "gated+cauchy", "oracle"]
    modes = ["smooth", "causal"]            # default ["smooth"]
    monitor = "monitors/mlp.npz"            # default for every pair; a pair may name its own
    baselines = { svm = "monitors/svm.npz" }  # optional gates of the svm/np/nr policies
    descriptor = "hog"                      # image descriptor when an input is a bag (default hog)
    rate_hz = 10.0                          # bag sampling rate (default 10)
    max_speed = 5.0                         # m/s and rad/s: odometry steps beyond these are refused
    max_yaw_rate = 6.283
    allow_partial = false                   # keep what a damaged bag still holds (default: the pair fails)
    odometry_bias = true                    # as compare's --odometry-bias; false: none (default: each policy's own)
    standardise_candidates = false          # standardised candidates for the topometric policies (default false)
    tolerance = 0.5                         # metres; default for every pair
    [topics]                                # topic names for bags; a pair may override some
    image = "/camera/image_raw"
    odom = "/odom"
    gt = "/ground_truth"
    [localizer]                             # the localizers' settings for every pair (docs/settings.md)
    fix_sigma_m = 2.0
    [localizer.odometry]
    sigma_per_m = [0.05, 0.02, 0.01]
    [[pairs]]
    name = "route1-2026-03-02"              # default: the query's file name without its suffix
    reference = "logs/route1_ref.bag"       # a bag or a traverse .npz
    query = "logs/route1_2026-03-02.mcap"
    # or, in place of reference and query: matches = "logs/corridor"  (a matched log, docs/matched_logs.md; its
    # tolerance is the log's unless given; the svm/np/nr baselines do not apply)
    tolerance = 0.5                         # also monitor, baselines, topics = {...} and the bag settings
    [pairs.localizer.graph]                 # this pair's own settings, laid over the top-level [localizer]
    causal_lag_s = 10.0

:func:`load_manifest` checks all of it before any work: every key known, every path present, every topic a bag
needs named, every policy known and able to run in every mode, names unique, every setting known and in range.
``odometry_bias`` is a shortcut for ``[localizer.graph] odometry_bias``; a manifest that gives both must give
one value.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vprfuse.app.configfile import SCHEMA
from vprfuse.app.inputs import BASELINE_KINDS
from vprfuse.errors import ConfigError, VprfuseError
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.settings import ROOT, config_from_dict, merge_settings

__all__ = ["InputSpec", "PairSpec", "SweepManifest", "load_manifest", "localizer_config"]

_EXTRACT_KEYS = set(SCHEMA["extract"])
#: The localizers' settings, as ``vprfuse compare``'s ``--odometry-bias`` and ``--standardise-candidates``.
_RUN_KEYS = ("odometry_bias", "standardise_candidates")
_TOP_KEYS = {"policies", "modes", "monitor", "baselines", "tolerance", "topics", "pairs", ROOT, *_RUN_KEYS}
_TOP_KEYS |= _EXTRACT_KEYS
_PAIR_KEYS = {
    "name",
    "reference",
    "query",
    "matches",
    "monitor",
    "baselines",
    "tolerance",
    "topics",
    ROOT,
} | _EXTRACT_KEYS
_TOPIC_KEYS = tuple(SCHEMA["topics"])
_BASELINES = tuple(BASELINE_KINDS)
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")


@dataclass(frozen=True)
class InputSpec:
    """One input of a pair: where it is and, for a bag, how to read it.

    ``label`` is the path as the manifest writes it; ``settings`` the :func:`vprfuse.app.inputs.bag_settings`
    of a bag (None for a traverse file).
    """

    path: str
    label: str
    settings: Mapping[str, Any] | None = None

    @property
    def is_bag(self) -> bool:
        return self.settings is not None


@dataclass(frozen=True)
class PairSpec:
    """One (reference, query) pair with its own monitor files and tolerance (m).

    ``localizer``: the settings the manifest gives this pair (its ``[pairs.localizer]`` laid over the top-level
    ``[localizer]``), as written; :func:`localizer_config` builds them. ``matches``: the pair is one matched log
    (``matches = "DIR"``; ``reference`` and ``query`` are then both its folder).
    """

    name: str
    reference: InputSpec
    query: InputSpec
    tolerance_m: float
    monitor: str
    baselines: Mapping[str, str] = field(default_factory=dict)
    localizer: Mapping[str, Any] = field(default_factory=dict)
    matches: bool = False


@dataclass(frozen=True)
class SweepManifest:
    """A validated manifest: every pair is localized with every policy in every mode.

    ``odometry_bias``: ``GraphConfig.odometry_bias`` (None: each policy's own); ``standardise_candidates``: the
    topometric policies' standardised candidates; ``localizer``: the top-level ``[localizer]`` table as written.
    """

    path: Path
    policies: tuple[str, ...]
    modes: tuple[str, ...]
    pairs: tuple[PairSpec, ...]
    odometry_bias: bool | None = None
    standardise_candidates: bool = False
    localizer: Mapping[str, Any] = field(default_factory=dict)


def localizer_config(settings: Mapping[str, Any], odometry_bias: bool | None = None) -> LocalizerConfig:
    """The settings a pair runs with: ``settings`` (:attr:`PairSpec.localizer`) with the ``odometry_bias``
    shortcut (None: not given) written into ``[localizer.graph]``."""
    shortcut = {} if odometry_bias is None else {"graph": {"odometry_bias": odometry_bias}}
    return config_from_dict(merge_settings(settings, shortcut))


class _Problems:
    """Every problem of a manifest, reported as one line: the first, and how many more."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, where: str, text: str) -> None:
        self.items.append(f"{where}: {text}")

    def raise_any(self) -> None:
        if self.items:
            more = (
                f" (and {len(self.items) - 1} more problem{'s' * (len(self.items) > 2)})" if len(self.items) > 1 else ""
            )
            raise ConfigError(f"{self.path}: {self.items[0]}{more}")


def load_manifest(path: str | os.PathLike[str]) -> SweepManifest:
    """Read and check a sweep manifest (module docstring).

    Raises
    ------
    ConfigError
        One line: the file, the first problem's field and what was expected, and how many other problems exist.
    """
    from vprfuse.app.inputs import bag_settings, input_kind
    from vprfuse.datasets.descriptors import available_descriptors
    from vprfuse.fusion.core.policies import MODES, get_policy, policy_set

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: manifest not found")
    try:
        doc = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    base = p.resolve().parent
    bad = _Problems(p)
    for k in sorted(set(doc) - _TOP_KEYS):
        bad.add(k, f"unknown key; expected one of {', '.join(sorted(_TOP_KEYS))}")

    modes = _str_list(doc.get("modes", ["smooth"]), "modes", bad)
    for m in modes:
        if m not in MODES:
            bad.add("modes", f"unknown mode {m!r}; expected smooth or causal")
    modes = [m for m in modes if m in MODES]
    if "policies" in doc:
        policies = _str_list(doc["policies"], "policies", bad)
    else:  # the compare set that every mode can run
        policies = [q for q in policy_set("compare", modes[0] if modes else "smooth") if _runs(q, modes)]
    if len(set(policies)) != len(policies):
        bad.add("policies", "a policy is listed twice")
    gates = set()
    for name in policies:
        try:
            pol = get_policy(name)
            for m in modes:
                pol.run_mode(m)
            gates.add(pol.gate)
        except VprfuseError as exc:
            bad.add("policies", str(exc))

    for k in _RUN_KEYS:
        if not isinstance(doc.get(k, False), bool):
            bad.add(k, f"expected true or false, got {doc[k]!r}")
    top_settings = _settings(doc.get(ROOT, {}), {}, "", ROOT, doc.get("odometry_bias"), bad)

    topics = _table(doc.get("topics", {}), "topics", bad)
    pairs_doc = doc.get("pairs")
    if not isinstance(pairs_doc, list) or not pairs_doc or not all(isinstance(q, dict) for q in pairs_doc):
        bad.add("pairs", "expected one or more [[pairs]] tables with reference and query")
        pairs_doc = []
    pairs: list[PairSpec] = []
    names: set[str] = set()
    descriptors = available_descriptors()
    for i, pd in enumerate(pairs_doc):
        where = f"pairs[{i}]"
        for k in sorted(set(pd) - _PAIR_KEYS):
            bad.add(f"{where}.{k}", f"unknown key; expected one of {', '.join(sorted(_PAIR_KEYS))}")
        inputs = {}
        log_tol = None
        if "matches" in pd:
            label = pd["matches"]
            if "reference" in pd or "query" in pd:
                bad.add(f"{where}.matches", "give reference and query, or matches (a matched log), not both")
            elif not isinstance(label, str) or not label:
                bad.add(f"{where}.matches", "expected the path of a matched-log folder")
            else:
                full = (base / label).resolve()
                log_tol = _log_tolerance(full, f"{where}.matches", bad)
                inputs = {role: (label, full, "matches") for role in ("reference", "query")}
        for role in () if "matches" in pd else ("reference", "query"):
            label = pd.get(role)
            if not isinstance(label, str) or not label:
                bad.add(f"{where}.{role}", "expected the path of a bag or a traverse .npz")
                continue
            full = (base / label).resolve()
            try:
                inputs[role] = (label, full, input_kind(full, role))
            except VprfuseError as exc:
                bad.add(f"{where}.{role}", str(exc))
        query = pd.get("query", pd.get("matches"))
        name = pd.get("name", Path(query).stem if isinstance(query, str) and query else None)
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            bad.add(f"{where}.name", f"{name!r}: expected letters, digits, '.', '_', '+', '-' (a folder name)")
        elif name in names:
            bad.add(f"{where}.name", f"{name!r} is used by another pair; names must be unique")
        names.add(str(name))
        where = f"pairs[{i}] ({name})"

        tol = pd.get("tolerance", doc.get("tolerance", log_tol))
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol <= 0:
            bad.add(f"{where}.tolerance", f"expected a positive number of metres (here or at the top), got {tol!r}")
        monitor = pd.get("monitor", doc.get("monitor"))
        monitor_path = _file(base, monitor, f"{where}.monitor", "monitor file (here or at the top)", bad)
        baselines = {}
        for k, v in (
            _table(doc.get("baselines", {}), "baselines", bad)
            | _table(pd.get("baselines", {}), f"{where}.baselines", bad)
        ).items():
            if k not in _BASELINES:
                bad.add(f"{where}.baselines", f"unknown gate {k!r}; expected svm, np or nr")
            else:
                baselines[k] = _file(base, v, f"{where}.baselines.{k}", "baseline monitor file", bad)
        for g in sorted((set(_BASELINES) - set(baselines)) & gates):
            bad.add(f"{where}.baselines", f"a policy gates on {g!r}; name its monitor file in baselines")

        pair_topics = topics | _table(pd.get("topics", {}), f"{where}.topics", bad)
        for k in sorted(set(pair_topics) - set(_TOPIC_KEYS)):
            bad.add(f"{where}.topics", f"unknown topic role {k!r}; expected one of {', '.join(_TOPIC_KEYS)}")
        extract = {k: pd[k] if k in pd else doc[k] for k in _EXTRACT_KEYS if k in pd or k in doc}
        if not isinstance(extract.get("allow_partial", False), bool):
            bad.add(f"{where}.allow_partial", f"expected true or false, got {extract['allow_partial']!r}")
        specs = {}
        for role, (label, full, kind) in inputs.items():
            settings = None
            if kind == "bag":
                settings = bag_settings(pair_topics, extract)
                _check_bag(settings, role, "oracle" in gates and role == "query", descriptors, f"{where}", bad)
            specs[role] = InputSpec(str(full), label, settings)
        pair_settings = _settings(pd.get(ROOT, {}), top_settings, where, f"pairs.{ROOT}", doc.get("odometry_bias"), bad)
        if log_tol is not None and baselines:
            bad.add(f"{where}.baselines", "the svm/np/nr baselines need descriptor distances; a matched log has none")
        if len(specs) == 2 and monitor_path and not bad.items:
            pair = PairSpec(str(name), specs["reference"], specs["query"], float(tol), monitor_path, baselines)
            pairs.append(dataclasses.replace(pair, localizer=pair_settings, matches=log_tol is not None))
    bad.raise_any()
    return SweepManifest(
        p,
        tuple(policies),
        tuple(modes),
        tuple(pairs),
        odometry_bias=doc.get("odometry_bias"),
        standardise_candidates=doc.get("standardise_candidates", False),
        localizer=top_settings,
    )


def _settings(
    given: Any, over: Mapping[str, Any], where: str, table: str, shortcut: Any, bad: _Problems
) -> dict[str, Any]:
    """A ``[localizer]`` table laid over ``over`` and checked (``{}`` after a problem); ``shortcut`` is the
    manifest's ``odometry_bias``, which must agree with the table's."""
    if not isinstance(given, Mapping):
        bad.add(f"{where}.{ROOT}" if where else ROOT, f"expected a table [{table}], got {given!r}")
        return dict(over)
    merged = merge_settings(over, given)
    try:
        config = config_from_dict(merged, root=table)
    except ConfigError as exc:
        bad.items.append(f"{where}: {exc}" if where else str(exc))
        return dict(over)
    in_table = given.get("graph", {}).get("odometry_bias") if isinstance(given.get("graph"), Mapping) else None
    if isinstance(shortcut, bool) and in_table is not None and config.graph.odometry_bias != shortcut:
        bad.add(
            f"{where}.odometry_bias" if where else "odometry_bias",
            f"odometry_bias = {str(shortcut).lower()} at the top and [{table}.graph] odometry_bias = "
            f"{str(in_table).lower()} disagree; give one",
        )
    return merged


def _runs(policy: str, modes: list[str]) -> bool:
    from vprfuse.fusion.core.policies import get_policy

    try:
        return all(get_policy(policy).run_mode(m) for m in modes)
    except VprfuseError:
        return False


def _check_bag(
    settings: Mapping[str, Any], role: str, need_gt: bool, descriptors: list[str], where: str, bad: _Problems
) -> None:
    """The topics and extraction settings a bag input needs, named."""
    if not settings["odom_topic"]:
        bad.add(f"{where}.topics.odom", f"the {role} is a bag; name its wheel-odometry topic")
    if not settings["image_topic"] and not settings["descriptor_topic"]:
        bad.add(f"{where}.topics.image", f"the {role} is a bag; name an image (or descriptor) topic")
    if (role == "reference" or need_gt) and not settings["gt_topic"]:
        why = "the reference's poses are the VPR fixes" if role == "reference" else "policy 'oracle' needs it"
        bad.add(f"{where}.topics.gt", f"the {role} is a bag; name its ground-truth topic ({why})")
    desc = settings["descriptor"]
    if desc is not None and desc not in descriptors:
        bad.add(f"{where}.descriptor", f"unknown descriptor {desc!r}; expected one of {', '.join(descriptors)}")
    for key in ("rate_hz", "max_speed", "max_yaw_rate"):  # the same checks as a --config file's [extract]
        expected = SCHEMA["extract"][key](settings[key])
        if expected:
            bad.add(f"{where}.{key}", f"expected {expected}, got {settings[key]!r}")
    for k in ("image_topic", "odom_topic", "gt_topic", "descriptor_topic"):
        if settings[k] is not None and not isinstance(settings[k], str):
            bad.add(f"{where}.topics.{k.removesuffix('_topic')}", f"expected a topic name, got {settings[k]!r}")


def _str_list(value: Any, where: str, bad: _Problems) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        bad.add(where, f"expected a non-empty list of names, got {value!r}")
        return []
    return list(value)


def _table(value: Any, where: str, bad: _Problems) -> dict[str, Any]:
    if not isinstance(value, dict):
        bad.add(where, f"expected a table, got {value!r}")
        return {}
    return dict(value)


def _log_tolerance(folder: Path, where: str, bad: _Problems) -> float | None:
    """The tolerance (m) a matched-log folder records (1 m where it gives none); None after a problem."""
    from vprfuse.datasets.matched_log import META_NAME

    meta = folder / META_NAME
    if not meta.is_file():
        bad.add(where, f"{folder}: not a matched log (no {META_NAME}; docs/matched_logs.md)")
        return None
    try:
        tol = json.loads(meta.read_text(encoding="utf-8")).get("tolerance_m", 1.0)
    except (OSError, ValueError, AttributeError) as exc:
        bad.add(where, f"{meta}: not a readable matched-log description ({exc})")
        return None
    return tol


def _file(base: Path, value: Any, where: str, what: str, bad: _Problems) -> str:
    if not isinstance(value, str) or not value:
        bad.add(where, f"expected the path of a {what}")
        return ""
    full = (base / value).resolve()
    if not full.is_file():
        bad.add(where, f"{value}: {what.split(' (')[0]} not found")
        return ""
    return str(full)
