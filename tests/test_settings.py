"""The localizers' settings as data: ``[localizer]`` in ``--config`` files and sweep manifests, the records that
``metrics.json`` / ``run.json`` / ``sweep.json`` keep of them, and ``vprfuse config --defaults``, on a small
generated world (a 40 m office route)."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from vprfuse.app.cli import build_parser, main
from vprfuse.app.commands.common import localizer_config
from vprfuse.app.configfile import SCHEMA, load_config
from vprfuse.app.inputs import load_monitors
from vprfuse.app.manifest import load_manifest
from vprfuse.app.settings_doc import PAGE_BEGIN, PAGE_END, settings_document, settings_page
from vprfuse.app.sweep import prepare_input, run_pair, sweep
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import ConfigError
from vprfuse.fusion.core.config import GraphConfig, LocalizerConfig, OdometryNoise
from vprfuse.fusion.core.observe import observe
from vprfuse.fusion.core.settings import config_from_dict, config_to_dict, settings_of
from vprfuse.fusion.evaluation.compare import compare_pair, run_policy
from vprfuse.integrity.training import train_monitor

TOLERANCE = 0.5
#: Far from the defaults (fix sigma = the 0.5 m tolerance, sigma_per_m = 0.02, 0.01, 0.01).
SETTINGS = "[localizer]\nfix_sigma_m = 3.0\n[localizer.odometry]\nsigma_per_m = [0.2, 0.1, 0.05]\n"


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A reference and a query traverse of a 40 m office route and a threshold monitor (cheap to fit)."""
    root = tmp_path_factory.mktemp("settings")
    train = [make_pair("office-train", c, seed=3, length_m=40.0, descriptor="hog") for c in ("normal", "adverse")]
    monitor, _ = train_monitor([(p.reference, p.query, TOLERANCE) for p in train], kind="threshold", progress=False)
    monitor.save(root / "thr.npz")
    test = make_pair("office", "adverse", seed=4, length_m=40.0, descriptor="hog")
    test.reference.save(root / "ref.npz")
    test.query.save(root / "qry.npz")
    return root


def _run_args(world: Path, out: Path, *more: str) -> list[str]:
    pair = ["--reference", str(world / "ref.npz"), "--query", str(world / "qry.npz")]
    return [*pair, "--monitor", str(world / "thr.npz"), "--tolerance", str(TOLERANCE), "--out", str(out), *more]


# ---------------------------------------------------------------------------------------------------------------
# the schema and the document
def test_defaults_document_parses_back_to_the_defaults(capsys):
    assert main(["config", "--defaults"]) == 0
    text = capsys.readouterr().out
    doc = tomllib.loads(text)
    assert config_from_dict(doc["localizer"]) == LocalizerConfig()
    lines = text.splitlines()
    table = None
    seen = set()
    for i, line in enumerate(lines):
        if line.startswith("[") and line.endswith("]"):
            table = line[1:-1]
        key = line.removeprefix("# ").split(" = ")[0]
        if " = " in line and table is not None and not line.startswith("# ") or line.endswith("(unset)"):
            seen.add((table, key))
            assert lines[i - 1].startswith("# "), line  # its meaning is the comment above it
    every = {(s.table, s.key) for s in settings_of()}
    assert seen == every and len(every) > 50
    unset = {(s.table, s.key) for s in settings_of() if s.default is None}
    assert ("localizer", "fix_sigma_m") in unset and all(
        k not in doc["localizer"] for t, k in unset if t == "localizer"
    )


def test_every_setting_has_its_meaning_from_the_docstring():
    for s in settings_of():
        assert len(s.meaning) > 20 and s.meaning.endswith("."), (s.table, s.key, s.meaning)
    meanings = {(s.table, s.key): s.meaning for s in settings_of()}
    assert meanings[("localizer.odometry", "sigma_per_m")] == "Added per metre of the step (m/m, m/m, rad/m)."
    # taken from OdometryNoise's own docstring, not a second copy
    assert "Added per metre of the step (m/m, m/m, rad/m)." in OdometryNoise.__doc__
    assert meanings[("localizer.graph", "causal_lag_s")].startswith("Fixed lag of the causal smoother")


def test_a_record_feeds_back_as_json_and_as_toml():
    config = LocalizerConfig(
        odometry=OdometryNoise(sigma_per_m=(0.2, 0.1, 0.05), covariance_mode="ignore"),
        fix_sigma_m=3.0,
        graph=GraphConfig(odometry_bias=True, kernel_params={**GraphConfig().kernel_params, "cauchy": 2.5}),
    )
    record = json.loads(json.dumps(config_to_dict(config)))
    assert record["odometry"]["sigma_per_m"] == [0.2, 0.1, 0.05] and record["topo"]["cell_m"] is None
    assert config_from_dict(record) == config
    assert config_from_dict(tomllib.loads(settings_document(config))["localizer"]) == config
    # a table changes only what it names; a dict field is laid over the default's
    partial = config_from_dict({"graph": {"kernel_params": {"huber": 2.0}}})
    assert partial.graph.kernel_params == {**GraphConfig().kernel_params, "huber": 2.0}
    assert partial.odometry == OdometryNoise() and partial.fix_sigma_m is None


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (
            "[localizer.odometry]\nsigma_per_meter = [0.1, 0.1, 0.1]\n",
            ["[localizer.odometry] sigma_per_meter", "'sigma_per_m'"],
        ),
        ("[localizer]\ncausal_lag_s = 2.0\n", ["[localizer] causal_lag_s", "[localizer.graph] causal_lag_s"]),
        ('[localizer]\nfix_sigma_m = "2"\n', ["[localizer] fix_sigma_m", "expected a number, got '2'"]),
        ("[localizer]\nfix_sigma_m = -1.0\n", ["[localizer] fix_sigma_m", "positive number of metres"]),
        ("[localizer.odometry]\nsigma0 = [0.1, 0.1]\n", ["[localizer.odometry] sigma0", "an array of 3 numbers"]),
        ('[localizer.graph]\ninit = "fast"\n', ["[localizer.graph] init", '"causal"', "'fast'"]),
        ("[localizer.graph]\nmax_iterations = 2.5\n", ["[localizer.graph] max_iterations", "an integer"]),
        ("[localizer.graph]\nrelinearize_skip = 0\n", ["[localizer.graph] relinearize_skip", ">= 1"]),
        ("[localizer.graph.kernel_params]\ncauchyy = 2.0\n", ["kernel_params.cauchyy", "'cauchy'"]),
        ("[localizer.topo]\nweight_min = 0.99\n", ["[localizer.topo] weight_min", "exceeds 'weight_max'"]),
        ("[localizer]\ngraph = 3\n", ["[localizer] graph", "expected a table [localizer.graph]"]),
        ("[localiser]\nfix_sigma_m = 1.0\n", ["'localiser'", "did you mean 'localizer'"]),
    ],
)
def test_mistakes_are_one_line_naming_file_table_and_key(tmp_path, text, needles):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    assert all(n in msg for n in needles), msg


# ---------------------------------------------------------------------------------------------------------------
# the command line
def test_unknown_key_is_one_line_exit_2_before_any_work(world, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SETTINGS.replace("sigma_per_m", "sigma_per_meter"))
    out = tmp_path / "out"
    argv = ["compare", *_run_args(world, out, "--config", str(cfg))]
    argv[argv.index(str(world / "ref.npz"))] = str(tmp_path / "no-such-reference.npz")  # never opened
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"vprfuse: error: {cfg}: [localizer.odometry] sigma_per_meter: unknown key; ")
    assert "did you mean 'sigma_per_m'?" in err[0]
    assert not out.exists()


def test_compare_config_changes_the_result_and_run_json_repeats_it(world, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SETTINGS)
    policies = ["gated", "ungated"]
    runs = {}
    for name, more in (("plain", []), ("set", ["--config", str(cfg)])):
        out = tmp_path / name
        assert main(["compare", *_run_args(world, out, "--policies", ",".join(policies), *more)]) == 0
        runs[name] = (json.loads((out / "metrics.json").read_text()), json.loads((out / "run.json").read_text()))
    for p in policies:
        assert runs["plain"][0][p]["along_track_mean_m"] != runs["set"][0][p]["along_track_mean_m"], p
    assert runs["plain"][1]["localizer"] == config_to_dict(LocalizerConfig())
    recorded = runs["set"][1]["localizer"]
    assert recorded["fix_sigma_m"] == 3.0 and recorded["odometry"]["sigma_per_m"] == [0.2, 0.1, 0.05]
    # the record alone repeats the run
    again = compare_pair(
        Traverse.load(world / "ref.npz"),
        Traverse.load(world / "qry.npz"),
        load_monitors(str(world / "thr.npz")),
        TOLERANCE,
        policies,
        config=config_from_dict(recorded),
    )["smooth"].table()
    for p in policies:
        assert again[p]["along_track_mean_m"] == pytest.approx(runs["set"][0][p]["along_track_mean_m"], abs=1e-9)


def test_each_of_the_two_settings_alone_changes_the_graph_answer(world):
    obs = observe(
        Traverse.load(world / "ref.npz"), Traverse.load(world / "qry.npz"), load_monitors(str(world / "thr.npz")), 0.5
    )
    tables = ("", "[localizer]\nfix_sigma_m = 3.0\n", "[localizer.odometry]\nsigma_per_m = [0.2, 0.1, 0.05]\n")
    means = [
        run_policy(obs, "gated", config=config_from_dict(tomllib.loads(t).get("localizer"))).metrics[
            "along_track_mean_m"
        ]
        for t in tables
    ]
    assert all(math.isfinite(m) for m in means)
    assert means[1] != means[0] and means[2] != means[0], means


def test_smooth_records_its_settings_and_the_flag_overrides_the_file(world, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SETTINGS + "[localizer.graph]\nodometry_bias = false\ncausal_lag_s = 3.0\n")
    out = tmp_path / "smooth"
    argv = ["smooth", *_run_args(world, out, "--config", str(cfg))]
    argv += ["--policy", "gated+cauchy", "--mode", "causal", "--odometry-bias"]
    assert main(argv) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["localizer"]["graph"]["odometry_bias"] is True  # the flag, over the file's false
    assert m["localizer"]["graph"]["causal_lag_s"] == 3.0 and m["localizer"]["fix_sigma_m"] == 3.0
    assert set(m["solver"]["odometry_bias"]) == {"scale", "heading_rate_rad_per_m"}  # and the bias was estimated
    without = build_parser().parse_args(["smooth", *_run_args(world, out, "--config", str(cfg))])
    assert localizer_config(without).graph.odometry_bias is False  # no flag: the file's value


def test_config_command_shows_a_files_settings(world, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SETTINGS)
    assert main(["config", "--config", str(cfg)]) == 0
    text = capsys.readouterr().out
    assert str(cfg) in text.splitlines()[0]
    assert config_from_dict(tomllib.loads(text)["localizer"]) == config_from_dict(tomllib.loads(SETTINGS)["localizer"])


# ---------------------------------------------------------------------------------------------------------------
# docs/settings.md
SETTINGS_PAGE = Path(__file__).resolve().parents[1] / "docs" / "settings.md"


def test_the_settings_page_holds_what_config_defaults_prints(capsys):
    page = SETTINGS_PAGE.read_text()
    block = page.partition(PAGE_BEGIN)[2].partition(PAGE_END)[0]
    assert main(["config", "--defaults"]) == 0
    printed = capsys.readouterr().out
    # the page leaves out the first line, which names the version
    assert block == "\n```toml\n" + printed.split("\n", 1)[1] + "```\n", (
        "docs/settings.md is out of date: run python -c "
        '"from vprfuse.app.settings_doc import refresh_settings_page as r; r()"'
    )
    assert settings_page(page) == page
    for s in settings_of():  # every key, under its own table
        table = block.partition(f"[{s.table}]\n")[2].partition("\n[")[0]
        assert f"\n{s.key} = " in table or f"# {s.key} = ...  (unset)" in table, s


def test_the_settings_page_names_every_config_file_key():
    page = SETTINGS_PAGE.read_text()
    other = page.partition("## The `--config` file's other tables")[2].partition("\n## ")[0]
    for table, keys in SCHEMA.items():
        assert f"`[{table}]`" in other, table
        for key in keys:
            assert f"| `{key}` |" in other, (table, key)


def test_the_settings_page_needs_its_markers():
    with pytest.raises(ValueError, match="needs the lines"):
        settings_page("# Settings\n\nno block here\n")
    page = settings_page(f"# Settings\n{PAGE_BEGIN}\nSTALE BLOCK\n{PAGE_END}\nafter\n")
    assert page.startswith("# Settings\n") and page.endswith(f"{PAGE_END}\nafter\n")
    assert "STALE BLOCK" not in page and "[localizer.topo]" in page


# ---------------------------------------------------------------------------------------------------------------
# sweep manifests
def _manifest(world: Path, name: str, top: str = "", pairs: tuple[str, ...] = ("", "")) -> Path:
    lines = ['policies = ["gated"]', 'monitor = "thr.npz"', f"tolerance = {TOLERANCE}", top]
    for i, own in enumerate(pairs):
        lines += ["[[pairs]]", f'name = "p{i}"', 'reference = "ref.npz"', 'query = "qry.npz"', own]
    path = world / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_manifest_settings_reach_every_pair_its_records_and_its_key(world, tmp_path):
    own = "[pairs.localizer]\nfix_sigma_m = 1.5\n"
    m = load_manifest(_manifest(world, "settings", SETTINGS, ("", own)))
    plain = load_manifest(_manifest(world, "plain"))
    expected = {
        "p0": config_from_dict(tomllib.loads(SETTINGS)["localizer"]),
        "p1": config_from_dict({"fix_sigma_m": 1.5, "odometry": {"sigma_per_m": [0.2, 0.1, 0.05]}}),
    }
    keys = {}
    for manifest, where in ((m, "set"), (plain, "plain")):
        for pair in manifest.pairs:
            ref, qry = (prepare_input(s, str(tmp_path / "cache")) for s in (pair.reference, pair.query))
            res = run_pair(pair, ref, qry, manifest.policies, manifest.modes, str(tmp_path / where), False)
            folder = tmp_path / where / pair.name
            record = json.loads((folder / "smooth" / "run.json").read_text())["localizer"]
            config = expected[pair.name] if where == "set" else LocalizerConfig()
            assert record == config_to_dict(config), (where, pair.name)
            keys[(where, pair.name)] = json.loads((folder / "result.json").read_text())["key"]
            if where == "set":  # the pair ran with those settings: compare with them gives its rows
                table = compare_pair(
                    Traverse.load(ref.path),
                    Traverse.load(qry.path),
                    load_monitors(pair.monitor),
                    TOLERANCE,
                    ["gated"],
                    config=config,
                )["smooth"].table()
                assert res["rows"][0]["along_track_mean_m"] == pytest.approx(table["gated"]["along_track_mean_m"])
    assert keys[("plain", "p0")] == keys[("plain", "p1")]  # same inputs, no settings
    assert len({keys[("set", "p0")], keys[("set", "p1")], keys[("plain", "p0")]}) == 3  # --resume tells them apart


@pytest.mark.slow
def test_sweep_json_records_the_settings_and_resume_keeps_them(world, tmp_path):
    own = "[pairs.localizer.odometry]\nsigma0 = [0.01, 0.01, 0.004]\n"
    path = _manifest(world, "swept", SETTINGS, ("", own))
    out = tmp_path / "sweep"
    rows = sweep(path, out, workers=1, progress=False)
    assert all(r["status"] == "ok" for r in rows)
    rec = json.loads((out / "sweep.json").read_text())
    top = config_from_dict(tomllib.loads(SETTINGS)["localizer"])
    assert rec["localizer"] == config_to_dict(top)
    assert "localizer" not in rec["pairs"]["p0"]  # as at the top
    assert rec["pairs"]["p1"]["localizer"]["odometry"]["sigma0"] == [0.01, 0.01, 0.004]
    assert rec["pairs"]["p1"]["localizer"]["fix_sigma_m"] == 3.0
    sweep(path, out, workers=1, progress=False, resume=True)
    assert all(p["resumed"] for p in json.loads((out / "sweep.json").read_text())["pairs"].values())


def test_manifest_settings_mistakes_fail_before_any_work(world):
    cases = {
        "unknown key": (
            SETTINGS.replace("sigma_per_m", "sigma_per_meter"),
            ("", ""),
            "settings-bad.toml: [localizer.odometry] sigma_per_meter: unknown key; did you mean 'sigma_per_m'?",
        ),
        "pair range": ("", ("", "[pairs.localizer.ekf]\nchi2_probability = 1.5\n"), "[pairs.localizer.ekf] chi2"),
        "not a table": ("localizer = 2.0", ("", ""), "localizer: expected a table [localizer]"),
        "shortcut disagrees": (
            "odometry_bias = true\n[localizer.graph]\nodometry_bias = false\n",
            ("", ""),
            "disagree; give one",
        ),
    }
    for what, (top, pairs, needle) in cases.items():
        path = _manifest(world, "settings-bad", top, pairs)
        with pytest.raises(ConfigError) as err:
            load_manifest(path)
        msg = str(err.value)
        assert needle in msg and "\n" not in msg, (what, msg)
        if what == "pair range":
            assert "pairs[1] (p1)" in msg, msg


def test_sweep_command_unknown_manifest_key_is_one_line_exit_2(world, tmp_path, capsys):
    path = _manifest(world, "sweep-bad", SETTINGS.replace("sigma_per_m", "sigma_per_meter"))
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"vprfuse: error: {path}: [localizer.odometry] sigma_per_meter: unknown key"), err[0]
    assert not out.exists()  # nothing started: no cluster, no folder
