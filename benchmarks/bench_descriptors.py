"""Descriptor speed on camera-sized frames: frames/s for 640x480 BGR images on two threads, cnn beside hog and sad.

``python -m benchmarks.bench_descriptors [--quick] [--frames N] [--threads 2]``

Target: a 10-minute log at 10 Hz (6000 frames) described in at most 2 minutes, i.e. >= 50 frames/s. Images are
upscaled synthetic-world frames (texture, not noise), decoded already: bag reading and image decoding are not
timed here (``bench_bags`` covers reading). Best of three runs.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from benchmarks.timing import best_of
from vprfuse.datasets.descriptors import get_descriptor

LOG_FRAMES = 6000  # 10 minutes at 10 Hz
TARGET_S = 120.0


def frames(n: int) -> np.ndarray:
    """``n`` BGR 640x480 uint8 frames made from a synthetic world's images."""
    from vprfuse.datasets.synthetic import make_pair

    grey = make_pair("campus", "normal", seed=0, length_m=15.0).reference.images
    out = np.empty((n, 480, 640, 3), dtype=np.uint8)
    for i in range(n):
        big = cv2.resize(grey[i % len(grey)], (640, 480), interpolation=cv2.INTER_LINEAR)
        out[i] = np.stack([big, np.roll(big, 3, axis=1), np.roll(big, 7, axis=0)], axis=-1)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="16 frames, one run (a smoke run)")
    ap.add_argument("--frames", type=int, default=256, help="frames per run (default 256)")
    ap.add_argument("--threads", type=int, default=2, help="torch and OpenCV threads (default 2)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    n, repeats = (16, 1) if args.quick else (args.frames, 3)
    imgs = frames(n)
    print(f"{n} frames 640x480 BGR, {args.threads} threads, best of {repeats}\n")
    print("| descriptor | d | frames/s | 10-min 10 Hz log (6000 frames) s | target <= 120 s |")
    print("|---|---|---|---|---|")
    for name in ("sad", "hog", "cnn"):
        desc = get_descriptor(name)
        desc.compute(imgs[:2])  # warm-up: first-call allocations, weights paged in
        t = best_of(lambda d=desc: d.compute(imgs), repeats)
        fps = n / t
        log_s = LOG_FRAMES / fps
        print(f"| {name} | {desc.dim} | {fps:.0f} | {log_s:.0f} | {'yes' if log_s <= TARGET_S else 'no'} |")


if __name__ == "__main__":
    main()
