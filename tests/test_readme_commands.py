"""The README's own-bag commands run exactly as written, on small bags of the demo's synthetic worlds."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from vprfuse.datasets.bags import BagTopics, write_bag
from vprfuse.datasets.synthetic import make_pair

README = Path(__file__).resolve().parent.parent / "README.md"
#: The topics the README's commands name.
TOPICS = BagTopics(image="/camera/image_raw/compressed", odom="/odom", gt="/ground_truth")


def own_bag_block() -> str:
    """The first fenced ``bash`` block of the README's "Using your own bags" section."""
    text = README.read_text()
    section = text.split("## Using your own bags\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert blocks, "README: no bash block under 'Using your own bags'"
    return blocks[0]


def test_the_block_names_no_placeholder():
    block = own_bag_block()
    assert "..." not in block and "<" not in block  # every command complete, nothing for the reader to fill in
    assert "--tolerance" in block  # recorded by extract, so train/smooth/compare run without one


@pytest.mark.slow
def test_readme_own_bag_commands_run_verbatim(tmp_path):
    # the demo's worlds, short: a training pair and a test pair, written under the README's names and topics
    for names, (preset, seed) in ((("train_ref", "train_qry"), ("office-train", 1)), (("ref", "qry"), ("office", 2))):
        pair = make_pair(preset, "adverse", seed=seed, length_m=30.0)
        for name, tr in zip(names, (pair.reference, pair.query), strict=True):
            write_bag(tr, tmp_path / f"{name}.bag", format="ros1", topics=TOPICS, image_format="compressed")
    (tmp_path / ".venv").symlink_to(sys.prefix)  # `source .venv/bin/activate` finds this interpreter's venv
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    done = subprocess.run(
        ["bash", "-e", "-c", own_bag_block()], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, f"README block failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    assert "vprfuse: error" not in done.stderr
    for out in ("ref.npz", "qry.npz", "mlp.npz", "svm.npz", "cmp.mcap"):
        assert (tmp_path / out).is_file(), out
    metrics = json.loads((tmp_path / "run_topo" / "metrics.json").read_text())
    assert metrics["policy"] == "topo+graph" and metrics["metrics"]["localized_fraction"] > 0
    compared = json.loads((tmp_path / "cmp" / "metrics.json").read_text())
    assert {"ungated", "gated", "oracle"} <= set(compared)
    assert (tmp_path / "exp2" / "tables.md").read_text().strip()
