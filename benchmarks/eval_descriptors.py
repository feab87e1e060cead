"""Recall of the image descriptors: ``cnn`` against ``hog`` and ``sad`` on Nordland and on the demo's worlds.

``python -m benchmarks.eval_descriptors [--quick]``: the report tables.
``python -m benchmarks.eval_descriptors --select [--quick]``: the sweep that chose ``cnn``'s layer, pooling and
input size, run only on data the report never uses.

Data splits (nothing chosen on what is reported):

- selection: Nordland places ``[0, 1000)`` (summer reference, winter query) and the demo's *training* worlds
  (``office-train``, and ``campus-train`` cut to 80 m; normal and adverse; seed 0), every 4th query frame;
- report: Nordland places ``[1000, 3576)`` (and, for comparison with the README baseline, all 3576, which include
  the selection part) and the demo's *test* worlds (``office``, ``campus``; normal and adverse; seed 0, the demo's).

R@k on Nordland: one of the k nearest references is within ±1 frame of the query's place. R@k on the worlds: one of
the k nearest is within the world's tolerance by docs/paper.md §2 labels (reference-to-reference error).
``cnn+pcaw`` is ``cnn`` whitened by PCA fitted on the reference traverse of the same set
(:mod:`vprfuse.datasets.whitening`): unsupervised, and available wherever the reference is.
"""

from __future__ import annotations

import argparse
import hashlib
import time
from dataclasses import dataclass

import numpy as np

from vprfuse.datasets.descriptors import get_descriptor, l2_normalise
from vprfuse.errors import VprfuseError

SELECT_PLACES = 1000
KS = (1, 5)


@dataclass
class RecallSet:
    """References and queries of one evaluation set with a ``topk -> correct`` rule."""

    name: str
    ref_images: np.ndarray
    qry_images: np.ndarray
    correct: object  # callable(topk [Nq, k]) -> bool [Nq, k]


def top_k(query: np.ndarray, ref: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` nearest references per query (unit-norm descriptors, Euclidean), shape (Nq, k)."""
    sim = query.astype(np.float32) @ ref.astype(np.float32).T
    part = np.argpartition(-sim, kth=min(k, sim.shape[1] - 1), axis=1)[:, :k]
    order = np.take_along_axis(sim, part, axis=1).argsort(axis=1)[:, ::-1]
    return np.take_along_axis(part, order, axis=1)


def recall_at(correct: np.ndarray, ks=KS) -> list[float]:
    """R@k for each k from a ``[Nq, K]`` correctness matrix of the ranked candidates."""
    return [float(correct[:, :k].any(axis=1).mean()) for k in ks]


def nordland_set(start: int, n: int | None, name: str, query_step: int = 1) -> RecallSet:
    from vprfuse.datasets.public import load_nordland_pair

    pair = load_nordland_pair(n_places=n, start=start)
    places = np.arange(0, len(pair.query), query_step)
    return RecallSet(
        name,
        pair.reference.images,
        pair.query.images[places],
        lambda topk: np.abs(topk - places[:, None]) <= 1,
    )


def world_set(preset: str, condition: str, seed: int = 0, query_step: int = 1, length_m=None) -> RecallSet:
    from vprfuse.datasets.synthetic import make_pair
    from vprfuse.integrity.matching import ground_truth

    pair = make_pair(preset, condition, seed, length_m=length_m)
    qxy = pair.query.gt_xyyaw[::query_step, :2]
    rxy = pair.reference.gt_xyyaw[:, :2]

    def correct(topk: np.ndarray) -> np.ndarray:
        cols = [ground_truth(qxy, rxy, topk[:, j], pair.tolerance_m).labels for j in range(topk.shape[1])]
        return np.stack(cols, axis=1).astype(bool)

    return RecallSet(f"{preset}-{condition}", pair.reference.images, pair.query.images[::query_step], correct)


def evaluate(sets: list[RecallSet], descriptors: dict[str, object], whiten_dim: int | None) -> list[str]:
    """One markdown row per set with R@1 / R@5 of every descriptor (and of whitened cnn)."""
    from vprfuse.datasets.whitening import PCAWhitening

    names = list(descriptors) + (["cnn+pcaw"] if "cnn" in descriptors and whiten_dim else [])
    head = "| set | refs | queries | " + " | ".join(f"{n} R@1 | {n} R@5" for n in names) + " |"
    lines = [head, "|" + "---|" * (3 + 2 * len(names))]
    cache: dict[tuple[str, bytes], np.ndarray] = {}  # normal and adverse share their reference

    def described(name: str, images: np.ndarray) -> np.ndarray:
        key = (name, hashlib.sha1(images.tobytes()).digest())
        if key not in cache:
            cache[key] = descriptors[name].compute(images)
        return cache[key]

    for s in sets:
        cells = []
        for name in descriptors:
            r, q = described(name, s.ref_images), described(name, s.qry_images)
            cells += recall_at(s.correct(top_k(q, r, max(KS))))
            if name == "cnn" and whiten_dim:
                w = PCAWhitening.fit(r, min(whiten_dim, len(r) - 1))
                cnn_w = recall_at(s.correct(top_k(w.apply(q), w.apply(r), max(KS))))
        if "cnn" in descriptors and whiten_dim:
            cells += cnn_w
        row = f"| {s.name} | {len(s.ref_images)} | {len(s.qry_images)} | " + " | ".join(f"{c:.3f}" for c in cells)
        lines.append(row + " |")
        print(lines[-1], flush=True)
    return lines


# ---- the selection sweep ----
SIZES = ((96, 48), (128, 64))
# the head (1280 channels, stride 32) is left out: global-pooled it was the weakest in a first look, and costly
LAYER_CHOICES = (4, 7, 10, 14)
GRIDS = ((1, 1), (2, 4), (4, 8))
POWERS = (1.0, 3.0)


def _pooled_all(net, size: tuple[int, int], images: np.ndarray, cache: dict) -> dict[tuple, np.ndarray]:
    """Every (size, layer, p, grid) pooling of ``images`` from one pass of ``net``; memoised on the pixels."""
    from vprfuse.datasets.cnn import gem_grid

    key = hashlib.sha1(images.tobytes()).digest()
    if key not in cache:
        out: dict[tuple, list[np.ndarray]] = {}
        for b in range(0, len(images), 64):
            maps = net.feature_maps(images[b : b + 64], list(LAYER_CHOICES))
            for layer, fmap in maps.items():
                for grid in GRIDS:
                    if grid[0] > fmap.shape[2] or grid[1] > fmap.shape[3]:
                        continue  # finer than the map: cells would repeat pixels
                    for p in POWERS:
                        v = gem_grid(fmap, grid, p).numpy().astype(np.float16)  # float16: memory only
                        out.setdefault((size, layer, p, grid), []).append(v)
        cache[key] = {k: l2_normalise(np.concatenate(v)) for k, v in out.items()}
    return cache[key]


def select(sets: list[RecallSet], sizes=SIZES, whiten_dims=(128, 256, 512)) -> list[str]:
    """R@1 / R@5 of every (input size, layer, GeM p, grid) on the selection sets; best mean R@1 first."""
    from vprfuse.datasets.cnn import LAYERS, CNNDescriptor
    from vprfuse.datasets.whitening import PCAWhitening

    results: dict[tuple, list[list[float]]] = {}
    for w, h in sizes:
        net = CNNDescriptor(layer=LAYER_CHOICES[-1], width=w, height=h)
        cache: dict[bytes, dict[tuple, np.ndarray]] = {}  # normal and adverse share their reference

        for s in sets:
            t0 = time.perf_counter()
            refs, qrys = (_pooled_all(net, (w, h), im, cache) for im in (s.ref_images, s.qry_images))
            for key in refs:
                r, q = refs[key], qrys[key]
                results.setdefault(key, []).append(recall_at(s.correct(top_k(q, r, max(KS)))))
            print(f"  size {w}x{h} {s.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    set_names = [s.name for s in sets]
    head = "| input | layer | p | grid | d | mean R@1 | " + " | ".join(f"{n} R@1/R@5" for n in set_names) + " |"
    lines = [head, "|" + "---|" * (6 + len(sets))]
    ranked = sorted(results, key=lambda k: -np.mean([r[0] for r in results[k]]))
    for key in ranked:
        (w, h), layer, p, grid = key
        d = LAYERS[layer][0] * grid[0] * grid[1]
        per = " | ".join(f"{r1:.3f}/{r5:.3f}" for r1, r5 in results[key])
        lines.append(
            f"| {w}x{h} | {layer} | {p:g} | {grid[0]}x{grid[1]} | {d} | "
            f"{np.mean([r[0] for r in results[key]]):.3f} | {per} |"
        )
    (w, h), layer, p, grid = ranked[0]
    best = CNNDescriptor(layer=layer, grid=grid, p=p, width=w, height=h)
    lines += ["", f"PCA whitening of the best, {best!r} (fitted on each set's reference):", ""]
    lines += ["| whitening dim | mean R@1 | " + " | ".join(f"{n} R@1/R@5" for n in set_names) + " |"]
    lines += ["|" + "---|" * (2 + len(sets))]
    described = [(best.compute(s.ref_images), best.compute(s.qry_images)) for s in sets]
    for dim in (None, *whiten_dims):
        rec = []
        for s, (r, q) in zip(sets, described, strict=True):
            if dim is not None:
                wt = PCAWhitening.fit(r, min(dim, len(r) - 1))
                r, q = wt.apply(r), wt.apply(q)
            rec.append(recall_at(s.correct(top_k(q, r, max(KS)))))
        per = " | ".join(f"{r1:.3f}/{r5:.3f}" for r1, r5 in rec)
        lines.append(f"| {dim or 'none'} | {np.mean([r[0] for r in rec]):.3f} | {per} |")
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--select", action="store_true", help="run the layer/pooling sweep on the selection sets")
    ap.add_argument("--quick", action="store_true", help="small sets (a smoke run; figures not comparable)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--whiten", type=int, default=256, help="PCA-whitening dimension of the cnn+pcaw column (0: off)")
    ap.add_argument("--query-step", type=int, default=1, help="report: every k-th query frame (all references)")
    ap.add_argument("--nordland-all", action="store_true", help="report: also all 3576 places (incl. selection)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    quick = args.quick
    try:
        if args.select:
            sets = [nordland_set(0, 60 if quick else SELECT_PLACES, f"nordland[0:{60 if quick else SELECT_PLACES}]")]
        else:
            n_test, k = (60 if quick else None), args.query_step
            sets = [nordland_set(SELECT_PLACES, n_test, f"nordland[{SELECT_PLACES}:{'+60' if quick else 'end'}]", k)]
            if args.nordland_all and not quick:
                sets.append(nordland_set(0, None, "nordland[all] (incl. selection)", k))
    except VprfuseError as exc:
        print(f"Nordland skipped: {exc}")
        sets = []
    length = 15.0 if quick else None
    if args.select:  # training worlds; campus-train shortened to 80 m and every 4th query: the sweep is long
        worlds = [("office-train", length, 4), ("campus-train", length or 80.0, 4)]
    else:
        worlds = [("office", length, args.query_step), ("campus", length, args.query_step)]
    sets += [world_set(p, c, 0, step, n) for p, n, step in worlds for c in ("normal", "adverse")]
    if args.select:
        sizes = SIZES[:1] if quick else SIZES
        print("\n".join(select(sets, sizes=sizes)))
    else:
        descs = {"sad": get_descriptor("sad"), "hog": get_descriptor("hog"), "cnn": get_descriptor("cnn")}
        print(f"cnn: {descs['cnn']!r}, d = {descs['cnn'].dim}\n")
        evaluate(sets, descs, args.whiten or None)
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
