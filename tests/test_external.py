"""Bring your own descriptors: frames out of a bag, descriptors computed by another program, back in."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from vprfuse.app.cli import main
from vprfuse.datasets.bags import BagTopics, ns_to_seconds, write_bag
from vprfuse.datasets.descriptors import get_descriptor
from vprfuse.datasets.external import attach_descriptors, read_descriptors, read_frames_csv
from vprfuse.datasets.synthetic import make_pair
from vprfuse.datasets.traverse import Traverse
from vprfuse.errors import DataError, VprfuseError
from vprfuse.integrity.training import check_monitor_fits

TOPICS = BagTopics(image="/cam/image", odom="/wheel/odom", gt="/gt/odom")
FLAGS = ["--image-topic", TOPICS.image, "--odom-topic", TOPICS.odom, "--gt-topic", TOPICS.gt]

# The "external pipeline": a separate program that knows nothing of traverses, only PNGs and frames.csv.
EXTERNAL_SCRIPT = textwrap.dedent(
    """
    import csv, sys
    import cv2, numpy as np
    from vprfuse.datasets.descriptors import get_descriptor

    frames, out = sys.argv[1], sys.argv[2]
    rows = list(csv.DictReader(open(frames + "/frames.csv")))
    images = np.stack([cv2.imread(frames + "/" + r["file"], cv2.IMREAD_UNCHANGED) for r in rows])
    stamps = np.array([int(r["stamp_ns"]) for r in rows], dtype=np.int64)
    desc = get_descriptor("hog").compute(images)
    if out.endswith(".h5"):
        import h5py
        with h5py.File(out, "w") as f:
            f["descriptors"] = desc[::-1]  # any row order: matched by stamp
            f["stamps_ns"] = stamps[::-1]
            f.attrs["name"] = "hog"
    elif out.endswith(".npy"):
        np.save(out, desc)  # rows in frame order, no stamps
    else:
        np.savez(out, descriptors=desc, stamps_ns=stamps, name=np.array("hog"))
    """
)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    pair = make_pair("office", "normal", seed=5, length_m=12.0)
    return write_bag(pair.query, tmp_path_factory.mktemp("bag") / "q.bag", format="ros1", topics=TOPICS)


@pytest.fixture(scope="module")
def frames(bag, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("frames") / "frames"
    assert main(["extract", str(bag), *FLAGS, "--images-out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def in_process(bag, tmp_path_factory) -> Traverse:
    out = tmp_path_factory.mktemp("inproc") / "hog.npz"
    assert main(["extract", str(bag), *FLAGS, "--descriptor", "hog", "--out", str(out)]) == 0
    return Traverse.load(out)


def _external(frames: Path, out: Path) -> Path:
    subprocess.run([sys.executable, "-c", EXTERNAL_SCRIPT, str(frames), str(out)], check=True, timeout=120)
    return out


def test_frames_out_are_the_sampled_images_with_their_stamps(frames, in_process):
    stamps, files = read_frames_csv(frames / "frames.csv")
    assert len(files) == len(in_process) and files[0] == "frame_000000.png"
    np.testing.assert_array_equal(ns_to_seconds(stamps), in_process.times_s)
    assert sorted(p.name for p in frames.glob("*.png")) == files


@pytest.mark.parametrize("suffix", [".npz", ".h5", ".npy"])
def test_round_trip_gives_the_in_process_traverse(suffix, bag, frames, in_process, tmp_path):
    desc_file = _external(frames, tmp_path / f"desc{suffix}")
    out = tmp_path / "byo.npz"
    rc = main(["extract", str(bag), *FLAGS, "--descriptors-from", str(desc_file), "--descriptor-name", "hog"])
    assert rc == 2  # --out or --images-out is required
    assert main(["extract", str(bag), *FLAGS, "--descriptors-from", str(desc_file), "--out", str(out)]) == 0
    byo = Traverse.load(out)
    np.testing.assert_array_equal(byo.times_s, in_process.times_s)
    np.testing.assert_array_equal(byo.odom_xyyaw, in_process.odom_xyyaw)
    np.testing.assert_array_equal(byo.gt_xyyaw, in_process.gt_xyyaw)
    np.testing.assert_array_equal(byo.descriptors, in_process.descriptors)
    want = "hog" if suffix != ".npy" else "external"
    assert byo.metadata["descriptor"] == want and byo.metadata["descriptor_dim"] == in_process.descriptors.shape[1]


def test_a_frame_without_descriptor_is_named(bag, frames, in_process, tmp_path, capsys):
    stamps, _ = read_frames_csv(frames / "frames.csv")
    d = in_process.descriptors
    path = tmp_path / "gap.npz"
    np.savez(path, descriptors=np.delete(d, 7, axis=0), stamps_ns=np.delete(stamps, 7))
    out = tmp_path / "o.npz"
    assert main(["extract", str(bag), *FLAGS, "--descriptors-from", str(path), "--out", str(out)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("vprfuse: error:")]
    assert len(err) == 1 and f"frame 7 at stamp {stamps[7]} ns" in err[0]
    assert not out.exists()


def test_rows_without_stamps_must_match_the_frame_count(in_process, tmp_path):
    path = tmp_path / "short.npy"
    np.save(path, in_process.descriptors[:-1])
    with pytest.raises(DataError, match=f"{len(in_process) - 1} descriptor rows without 'stamps_ns'"):
        attach_descriptors(in_process, read_descriptors(path))


def test_bad_descriptor_files_are_refused(tmp_path):
    bad = tmp_path / "nan.npz"
    np.savez(bad, descriptors=np.array([[1.0, np.nan]]))
    with pytest.raises(DataError, match="row 0"):
        read_descriptors(bad)
    dup = tmp_path / "dup.npz"
    np.savez(dup, descriptors=np.ones((2, 3)), stamps_ns=np.array([5, 5]))
    with pytest.raises(DataError, match="repeats stamp 5"):
        read_descriptors(dup)
    whole = tmp_path / "whole.npz"
    np.savez(whole, descriptors=np.ones((50, 64), np.float32), stamps_ns=np.arange(50))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole.read_bytes()[:1000])  # a copy that stopped part-way: no zip directory
    with pytest.raises(DataError, match="cut.npz: cannot read as .npz \\(not a whole .npz archive"):
        read_descriptors(cut)
    flipped = bytearray(whole.read_bytes())
    flipped[len(flipped) // 2] ^= 0xFF  # the CRC of the member catches it
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(DataError, match="flip.npz: cannot read as .npz"):
        read_descriptors(tmp_path / "flip.npz")
    png = tmp_path / "image.npy"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(DataError, match="image.npy: cannot read as .npy"):
        read_descriptors(png)
    np.save(tmp_path / "d.npy", np.ones((3, 4), np.float32))
    header = bytearray((tmp_path / "d.npy").read_bytes())
    header[20:29] = b"((((((((("  # numpy's header parser fails in the tokenizer
    (tmp_path / "hdr.npy").write_bytes(bytes(header))
    with pytest.raises(DataError, match="hdr.npy: cannot read as .npy"):
        read_descriptors(tmp_path / "hdr.npy")


def test_monitors_refuse_a_descriptor_of_another_name_or_dimension(in_process, tmp_path):
    class Trained:
        training_context = {"descriptor": "hog", "descriptor_dim": in_process.descriptors.shape[1]}

    path = tmp_path / "netvlad.npz"
    rng = np.random.default_rng(0)
    np.savez(path, descriptors=rng.normal(size=(len(in_process), 64)), name=np.array("netvlad"))
    ext = attach_descriptors(in_process, read_descriptors(path))
    assert np.allclose(np.linalg.norm(ext.descriptors, axis=1), 1.0)
    with pytest.raises(VprfuseError, match="trained on 'hog'"):
        check_monitor_fits(Trained(), ext)
    check_monitor_fits(Trained(), in_process)


def test_whitening_from_the_command_line(bag, in_process, tmp_path):
    ref, qry = tmp_path / "ref.npz", tmp_path / "qry.npz"
    assert main(["extract", str(bag), *FLAGS, "--whiten", "16", "--out", str(ref)]) == 0
    assert main(["extract", str(bag), *FLAGS, "--whiten-from", str(ref), "--out", str(qry)]) == 0
    r, q = Traverse.load(ref), Traverse.load(qry)
    assert r.metadata["descriptor"] == q.metadata["descriptor"] == "hog+pcaw" and r.descriptors.shape[1] == 16
    assert r.whitening.fingerprint == q.whitening.fingerprint
    np.testing.assert_array_equal(q.descriptors, r.descriptors)  # the same log, whitened alike
    plain = tmp_path / "plain.npz"
    in_process.save(plain)
    assert main(["extract", str(bag), *FLAGS, "--whiten-from", str(plain), "--out", str(tmp_path / "x.npz")]) == 2
    assert (
        main(["extract", str(bag), *FLAGS, "--whiten", "--whiten-from", str(ref), "--out", str(tmp_path / "y.npz")])
        == 2
    )
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "y.npz").exists()


def test_whitening_lengths_are_checked_before_the_log_is_read(bag, tmp_path, monkeypatch, capsys):
    sad = tmp_path / "sad.npz"
    assert main(["extract", str(bag), *FLAGS, "--descriptor", "sad", "--whiten", "8", "--out", str(sad)]) == 0
    capsys.readouterr()

    def unread(*args, **kwargs):
        raise AssertionError("the bag was read")

    monkeypatch.setattr("vprfuse.app.inputs.read_bag", unread)
    hog_dim = get_descriptor("hog").dim
    assert main(["extract", str(bag), *FLAGS, "--whiten", "100000", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    expected = f"--whiten: expected at most the descriptor length, {hog_dim} (fewer if the log has fewer frames)"
    assert err == f"vprfuse: error: {expected}, got 100000\n"
    assert main(["extract", str(bag), *FLAGS, "--whiten-from", str(sad), "--out", str(tmp_path / "y.npz")]) == 2
    sad_dim = Traverse.load(sad).whitening.input_dim
    assert f"its whitening takes descriptors of length {sad_dim}, but this log's are {hog_dim} long" in (
        capsys.readouterr().err
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sad.npz"]
