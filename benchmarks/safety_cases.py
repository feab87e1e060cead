"""The data-safety cases (data loss, tracebacks, litter, precision, empties): exit code, message, what is left on disk.

Not a speed benchmark: it prints the before/after table of docs/safety.md's cases, one markdown row per case, by
running the real ``vprfuse`` command in subprocesses on small synthetic data under ``OUT_DIR``. Run it on a
checkout of each version to compare: ``python -m benchmarks.safety_cases OUT_DIR [case_name ...]``. As root, the
read-only case runs the command without CAP_DAC_OVERRIDE (util-linux ``setpriv``).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else "safety_cases_out").resolve()
PY = sys.executable


def run(args, cwd=None, stdin=None, env=None, shell=False):
    if shell:
        p = subprocess.run(args, cwd=cwd, capture_output=True, text=True, shell=True, env=env)
    else:
        p = subprocess.run([PY, "-m", "vprfuse", *args], cwd=cwd, capture_output=True, text=True, env=env)
    return p


def pick(lines):
    lines = [ln for ln in lines if ln.strip()]
    tb = any("Traceback" in ln for ln in lines)
    errs = [ln for ln in lines if ln.startswith("vprfuse:")]
    return ("[traceback] " if tb else "") + (errs[-1] if errs else lines[-1] if lines else "")


def last(p):
    return pick(p.stderr.splitlines())


def listing(d: Path) -> str:
    if not d.exists():
        return "(absent)"
    return " ".join(sorted(p.name for p in d.iterdir()))


def setup() -> dict:
    from vprfuse.datasets.bags import BagTopics, write_bag
    from vprfuse.datasets.synthetic import make_pair

    data = ROOT / "data"
    if (data / "done").exists():
        return json.loads((data / "done").read_text())
    data.mkdir(parents=True, exist_ok=True)
    pair = make_pair("office", "adverse", seed=4, length_m=25.0, descriptor="hog")
    train = make_pair("office-train", "normal", seed=3, length_m=25.0, descriptor="hog")
    for tr in (pair.reference, pair.query, train.reference, train.query):
        tr.images = None
        tr.metadata["tolerance_m"] = 0.5
    out = {
        "ref": str(pair.reference.save(data / "ref.npz")),
        "qry": str(pair.query.save(data / "qry.npz")),
        "tref": str(train.reference.save(data / "tref.npz")),
        "tqry": str(train.query.save(data / "tqry.npz")),
    }
    short = pair.query.subset(np.flatnonzero(pair.query.odometer_m < 7.0))
    out["short"] = str(short.save(data / "short.npz"))
    pair2 = make_pair("office", "adverse", seed=4, length_m=25.0)
    out["bag"] = str(write_bag(pair2.query, data / "q.bag", format="ros1", topics=BagTopics()))
    p = run(
        [
            "train",
            "--pair",
            out["tref"],
            out["tqry"],
            "--tolerance",
            "0.5",
            "--epochs",
            "3",
            "--out",
            str(data / "mlp.npz"),
        ]
    )
    assert p.returncode == 0, p.stderr
    out["mon"] = str(data / "mlp.npz")
    (data / "done").write_text(json.dumps(out))
    return out


def pair(d):
    return ["--reference", d["ref"], "--query", d["qry"], "--monitor", d["mon"]]


def case_force_cwd(d):
    w = ROOT / "cwd_case"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    for k in ("ref", "qry", "mon"):
        shutil.copy(d[k], w)
    (w / "notes.txt").write_text("my notes")
    (w / "run").mkdir()
    p = run(
        ["smooth", "--reference", "ref.npz", "--query", "qry.npz", "--monitor", "mlp.npz", "--out", ".", "--force"],
        cwd=w,
    )
    return p.returncode, last(p), listing(w)


def case_force_foreign_dir(d):
    w = ROOT / "foreign"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    (w / "thesis.tex").write_text("years of work")
    p = run(["smooth", *pair(d), "--out", str(w), "--force"])
    return p.returncode, last(p), listing(w)


def case_force_input_dir(d):
    w = ROOT / "inputs_dir"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    shutil.copy(d["qry"], w)
    p = run(
        [
            "smooth",
            "--reference",
            d["ref"],
            "--query",
            str(w / "qry.npz"),
            "--monitor",
            d["mon"],
            "--out",
            str(w),
            "--force",
        ]
    )
    return p.returncode, last(p), listing(w)


def case_force_file(d):
    w = ROOT / "ffile"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    target = w / "notes.npz"
    np.savez(target, mine=np.arange(3))
    p = run(
        [
            "extract",
            d["bag"],
            "--image-topic",
            "/camera/image_raw",
            "--odom-topic",
            "/odom",
            "--out",
            str(target),
            "--force",
        ]
    )
    kept = "kept" if "mine" in np.load(target).files else "REPLACED"
    return p.returncode, last(p), f"user file {kept}; {listing(w)}"


def _child(code: str, args: list[str]) -> subprocess.Popen:
    prog = (
        "import sys, time\n"
        "import vprfuse.app.outputs as o\n"
        f"{code}\n"
        "from vprfuse.app.cli import main\n"
        f"sys.exit(main({args!r}))\n"
    )
    return subprocess.Popen([PY, "-c", prog], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


PAUSE_IN_TUM = (
    "orig = o.write_tum\n"
    "def slow(*a, **k):\n"
    "    r = orig(*a, **k); print('PAUSE', flush=True); time.sleep(30); return r\n"
    "o.write_tum = slow\n"
)


def _signal_case(d, sig, name, force=False, pause=PAUSE_IN_TUM):
    w = ROOT / f"sig_{name}"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    out = w / "run"
    if force:
        p = run(["smooth", *pair(d), "--out", str(out)])
        assert p.returncode == 0, p.stderr
        before = listing(out)
    ch = _child(pause, ["smooth", *pair(d), "--out", str(out), *(["--force"] if force else [])])
    line = ch.stdout.readline()
    assert "PAUSE" in line, (line, ch.stderr.read())
    ch.send_signal(sig)
    try:
        _, err = ch.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        ch.kill()
        _, err = ch.communicate()
        return "hung (killed)", "", listing(w)
    msg = pick(err.splitlines())
    state = listing(w)
    if force:
        state += f" | run/: {listing(out)} (before: {before})"
    return ch.returncode, msg, state


def case_sigterm(d):
    return _signal_case(d, signal.SIGTERM, "term")


def case_sighup(d):
    return _signal_case(d, signal.SIGHUP, "hup")


def case_force_interrupt(d):
    """SIGINT while --force removes the old output (the old code deletes it before renaming the new one in)."""
    pause = (
        "import shutil\n"
        "orig = shutil.rmtree\n"
        "done = []\n"
        "def slow(path, *a, **k):\n"
        "    import os\n"
        "    names = sorted(os.listdir(path)) if os.path.isdir(path) else []\n"
        "    if len(names) > 1 and not done:\n"
        "        done.append(1)\n"
        "        for n in names[: len(names) // 2]:\n"
        "            p = os.path.join(path, n)\n"
        "            (orig(p) if os.path.isdir(p) else os.unlink(p))\n"
        "        print('PAUSE', flush=True); time.sleep(30)\n"
        "    return orig(path, *a, **k)\n"
        "shutil.rmtree = slow\n"
    )
    return _signal_case(d, signal.SIGINT, "int_force", force=True, pause=pause)


def case_sigkill_sweep(d):
    w = ROOT / "sig_kill"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    out = w / "run"
    ch = _child(PAUSE_IN_TUM, ["smooth", *pair(d), "--out", str(out)])
    assert "PAUSE" in ch.stdout.readline()
    ch.kill()
    ch.communicate()
    after_kill = listing(w)
    p = run(["smooth", *pair(d), "--out", str(out)])
    return p.returncode, f"after SIGKILL: {after_kill}", f"after a new run: {listing(w)}"


def case_extract_litter(d):
    w = ROOT / "extract_litter"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    pause = (
        "import numpy as np\n"
        "orig = np.savez_compressed\n"
        "def slow(*a, **k):\n"
        "    r = orig(*a, **k); print('PAUSE', flush=True); time.sleep(30); return r\n"
        "np.savez_compressed = slow\n"
    )
    ch = _child(
        pause,
        ["extract", d["bag"], "--image-topic", "/camera/image_raw", "--odom-topic", "/odom", "--out", str(w / "x.npz")],
    )
    assert "PAUSE" in ch.stdout.readline()
    ch.send_signal(signal.SIGTERM)
    _, err = ch.communicate(timeout=30)
    return ch.returncode, pick(err.splitlines()), listing(w)


def case_umask(d):
    w = ROOT / "umask"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    p = run(["smooth", *pair(d), "--out", str(w / "run")])
    run(["extract", d["bag"], "--image-topic", "/camera/image_raw", "--odom-topic", "/odom", "--out", str(w / "x.npz")])
    run(["train", "--pair", d["tref"], d["tqry"], "--tolerance", "0.5", "--epochs", "1", "--out", str(w / "m.npz")])
    modes = {n: oct(stat.S_IMODE((w / n).stat().st_mode)) for n in ("run", "x.npz", "m.npz") if (w / n).exists()}
    fr = w / "run" / "frames.csv"
    if fr.exists():
        modes["run/frames.csv"] = oct(stat.S_IMODE(fr.stat().st_mode))
    return p.returncode, "umask 022", json.dumps(modes)


def case_readonly(d):
    w = ROOT / "ro"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    w.chmod(0o555)
    t0 = time.time()
    cmd = [PY, "-m", "vprfuse", "smooth", *pair(d), "--out", str(w / "run")]
    if os.getuid() == 0:
        cmd = ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--", *cmd]
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.time() - t0
    w.chmod(0o755)
    return p.returncode, last(p), f"{listing(w)}; {dt:.1f} s (as uid {os.getuid()})"


def case_tolerance(d):
    w = ROOT / "tol"
    shutil.rmtree(w, ignore_errors=True)
    p = run(["smooth", *pair(d), "--tolerance", "1e4", "--out", str(w)])
    return p.returncode, last(p), listing(w)


def case_tolerance_nan(d):
    w = ROOT / "tolnan"
    shutil.rmtree(w, ignore_errors=True)
    p = run(["smooth", *pair(d), "--tolerance", "nan", "--out", str(w)])
    return p.returncode, last(p), listing(w)


def case_toml(d):
    cfg = ROOT / "bad.toml"
    cfg.write_text('topics = "/camera/image_raw"\n')
    p = run(["extract", d["bag"], "--config", str(cfg), "--out", str(ROOT / "toml.npz")])
    return p.returncode, last(p), "toml.npz " + ("exists" if (ROOT / "toml.npz").exists() else "absent")


def case_long_name(d):
    w = ROOT / "long"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    t0 = time.time()
    p = run(["smooth", *pair(d), "--out", str(w / ("x" * 300))])
    return p.returncode, last(p), f"{listing(w)}; {time.time() - t0:.1f} s"


def case_broken_pipe(d):
    p = run(f"{PY} -m vprfuse inspect {d['bag']} | head -3", shell=True)
    return p.returncode, last(p), "-"


def case_argparse(d):
    p = run(["smooth", "--reference", d["ref"]])
    return p.returncode, " / ".join(ln for ln in p.stderr.splitlines() if ln.strip())[-160:], "-"


def case_csv_precision(d):
    w = ROOT / "csvprec"
    shutil.rmtree(w, ignore_errors=True)
    p = run(["smooth", *pair(d), "--out", str(w)])
    with open(w / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = [r["time_s"] for r in rows[:400]]
    from vprfuse.datasets.traverse import Traverse

    q = Traverse.load(d["qry"])
    exact = sum(float(r["time_s"]) == x for r, x in zip(rows, q.times_s, strict=False))
    return p.returncode, f"{len(set(t))} distinct time_s in the first {len(t)} rows", f"{exact}/{len(rows)} exact"


def case_short(d):
    w = ROOT / "short"
    shutil.rmtree(w, ignore_errors=True)
    p = run(["smooth", "--reference", d["ref"], "--query", d["short"], "--monitor", d["mon"], "--out", str(w)])
    m = json.loads((w / "metrics.json").read_text()) if (w / "metrics.json").exists() else {}
    mm = m.get("metrics", {})
    nulls = sum(v is None for v in mm.values())
    return (
        p.returncode,
        last(p) or "(stderr empty)",
        f"metrics.json: {nulls}/{len(mm)} null, not_scored={m.get('not_scored')!r}",
    )


def case_force_interrupt_before_swap(d):
    return _signal_case(d, signal.SIGINT, "int_before", force=True)


def case_force_ok(d):
    w = ROOT / "force_ok"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    run(["smooth", *pair(d), "--out", str(w / "run")])
    (w / "run" / "old.txt").write_text("x")
    p = run(["smooth", *pair(d), "--policy", "ungated", "--out", str(w / "run"), "--force"])
    m = json.loads((w / "run" / "metrics.json").read_text())
    return p.returncode, last(p) or "(ok)", f"{listing(w)} | run/: {listing(w / 'run')} policy={m['policy']}"


def train_threshold(d, out, *extra):
    return run(["train", "--pair", d["tref"], d["tqry"], "--tolerance", "0.5", "--kind", "threshold",
                "--out", str(out), *extra])  # fmt: skip


def case_train_over_traverse(d):
    w = ROOT / "train_over"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    shutil.copy(d["qry"], w / "q.npz")
    p = train_threshold(d, w / "q.npz", "--force")
    kind = "traverse" if "times_s" in np.load(w / "q.npz").files else "monitor (the traverse is gone)"
    return p.returncode, last(p), f"q.npz is a {kind} file"


def case_short_allowed(d):
    w = ROOT / "short_ok"
    shutil.rmtree(w, ignore_errors=True)
    p = run(
        [
            "smooth",
            "--reference",
            d["ref"],
            "--query",
            d["short"],
            "--monitor",
            d["mon"],
            "--out",
            str(w),
            "--allow-unscored",
        ]
    )
    m = json.loads((w / "metrics.json").read_text()) if (w / "metrics.json").exists() else {}
    return p.returncode, last(p), f"not_scored={m.get('not_scored')!r}"


def case_never_localized(d):
    from vprfuse.datasets.traverse import Traverse

    w = ROOT / "never"
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir()
    q = Traverse.load(d["qry"])
    q.descriptors = q.descriptors + np.float32(1000.0)  # a blinded camera: every match far, every fix rejected
    q.save(w / "far.npz")
    p = train_threshold(d, w / "thr.npz")
    assert p.returncode == 0, p.stderr
    p = run(
        [
            "smooth",
            "--reference",
            d["ref"],
            "--query",
            str(w / "far.npz"),
            "--monitor",
            str(w / "thr.npz"),
            "--out",
            str(w / "run"),
        ]
    )
    m = json.loads((w / "run" / "metrics.json").read_text()) if (w / "run" / "metrics.json").exists() else {}
    mm = m.get("metrics", {})
    nulls = sum(v is None for v in mm.values())
    return p.returncode, last(p), f"metrics.json: {nulls}/{len(mm)} null, not_scored={m.get('not_scored')!r}"


CASES = [
    case_force_cwd,
    case_force_foreign_dir,
    case_force_input_dir,
    case_force_file,
    case_force_interrupt,
    case_sigterm,
    case_sighup,
    case_sigkill_sweep,
    case_extract_litter,
    case_umask,
    case_readonly,
    case_tolerance,
    case_tolerance_nan,
    case_toml,
    case_long_name,
    case_broken_pipe,
    case_argparse,
    case_csv_precision,
    case_short,
    case_force_interrupt_before_swap,
    case_force_ok,
    case_train_over_traverse,
    case_short_allowed,
    case_never_localized,
]

if __name__ == "__main__":
    os.umask(0o022)
    d = setup()
    only = sys.argv[2:]
    for c in CASES:
        if only and c.__name__ not in only:
            continue
        try:
            rc, msg, disk = c(d)
        except Exception as exc:  # noqa: BLE001
            rc, msg, disk = "harness", repr(exc)[:200], ""
        print(f"| {c.__name__[5:]} | {rc} | {msg[:200]} | {disk[:300]} |", flush=True)
