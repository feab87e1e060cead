"""Speed of reading a 10-minute bag log into a traverse, with and without computing descriptors while reading.

Run ``python -m benchmarks.bench_bags``. The benchmark first writes a 10-minute log (6,000 frames at 10 Hz, 64x32
grey images from :mod:`vprfuse.datasets.synthetic`, odometry and ground truth on their own topics) as ROS1 and as ROS2
mcap into a temporary folder, then times, on the same bags in the same run:

* reading alone: :func:`vprfuse.datasets.bags.read_traverse` decoding and keeping every image (the baseline);
* reading + descriptors: ``read_traverse(..., descriptor=name)``, which describes images in batches while reading;
* reading + a per-frame loop: reading as above, then ``compute`` on one image at a time (the unbatched baseline).

Each figure is the best of ``--repeats`` runs; frames/s counts traverse rows produced.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.timing import best_of
from vprfuse.datasets import bags
from vprfuse.datasets.traverse import Traverse

IMAGE_TOPIC = "/camera/image_raw"


def make_log(n_frames: int, seed: int = 0) -> Traverse:
    """A ``n_frames`` traverse at 10 Hz with 32x64 grey images (synthetic world if available, else noise blobs)."""
    try:
        from vprfuse.datasets.synthetic import make_pair
    except ImportError:
        make_pair = None
    if make_pair is not None:
        # ~0.5 m/s at 10 Hz: 0.05 m per frame, plus a margin for the query/reference trimming
        ref = make_pair("campus", seed=seed, length_m=n_frames * 0.05 + 5.0).reference
        if len(ref) >= n_frames:
            return ref.subset(slice(0, n_frames))
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (64, 32, 64), dtype=np.uint8)
    images = base[np.arange(n_frames) % 64]
    s = np.arange(n_frames) * 0.05
    odom = np.c_[s, np.zeros(n_frames), np.zeros(n_frames)]
    return Traverse(1.7e9 + np.arange(n_frames) * 0.1, odom, odom.copy(), images=images, metadata={})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=6_000, help="frames at 10 Hz (6,000 = 10 minutes)")
    parser.add_argument("--descriptors", nargs="+", default=["sad", "hog"])
    parser.add_argument("--formats", nargs="+", default=["ros1", "ros2-mcap"], choices=bags.FORMATS)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)

    from vprfuse.datasets.descriptors import get_descriptor

    log = make_log(args.frames)
    h, w = log.images.shape[1:3]
    print(f"bag read benchmark: {len(log)} frames at 10 Hz ({len(log) / 600:.1f} min), {w}x{h} mono8 images")
    header = f"{'format':<11}{'task':<34}{'time s':>9}{'frames/s':>11}{'x read alone':>14}"
    rows: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench_bags_") as tmp:
        for fmt in args.formats:
            path = Path(tmp) / ("log.bag" if fmt == "ros1" else f"log-{fmt}")
            t_write = best_of(lambda fmt=fmt, path=path: bags.write_bag(log, path, format=fmt, overwrite=True), 1)
            size_mb = sum(f.stat().st_size for f in ([path] if path.is_file() else path.iterdir())) / 1e6

            def read(path: Path = path, **kw: object) -> Traverse:
                return bags.read_traverse(path, IMAGE_TOPIC, "/odom", gt_topic="/ground_truth/odom", **kw)

            check = read()
            if not np.array_equal(check.images, log.images) or len(check) != len(log):
                raise SystemExit(f"bench_bags: {fmt} log did not read back identically")
            t_read = best_of(read, args.repeats)
            n = len(log)
            rows.append(f"{fmt:<11}{'write_bag':<34}{t_write:>9.3f}{n / t_write:>11.0f}{'':>14}  ({size_mb:.1f} MB)")
            rows.append(f"{fmt:<11}{'read alone (images kept)':<34}{t_read:>9.3f}{n / t_read:>11.0f}{1.0:>14.2f}")
            for name in args.descriptors:
                model = get_descriptor(name)

                def batched(name: str = name) -> np.ndarray:
                    return read(descriptor=name).descriptors

                def per_frame(model=model) -> np.ndarray:
                    images = read().images
                    return np.concatenate([model.compute(images[i : i + 1]) for i in range(len(images))])

                a, b = batched(), per_frame()
                if a.shape != b.shape or not np.allclose(a, b, atol=1e-5):
                    raise SystemExit(f"bench_bags: batched and per-frame {name} descriptors disagree")
                t_batch = best_of(batched, args.repeats)
                t_loop = best_of(per_frame, args.repeats)
                for task, t in (
                    (f"read + {name} (batched, in reader)", t_batch),
                    (f"read + {name} per-frame loop", t_loop),
                ):
                    rows.append(f"{fmt:<11}{task:<34}{t:>9.3f}{n / t:>11.0f}{t_read / t:>14.2f}")
    print(header)
    print("\n".join(rows))
    print("x read alone = read-alone time / task time (1.0 = as fast as reading alone); best of", args.repeats)


if __name__ == "__main__":
    main()
