"""``vprfuse extract BAG``: a bag read into a traverse file (descriptors, odometry, ground truth) and/or a folder
of frames; descriptors from another tool and PCA whitening."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from vprfuse.app.commands import common
from vprfuse.errors import VprfuseError


def _whitening_source(args: argparse.Namespace):
    """The reference traverse whose whitening ``--whiten-from`` names, checked before any work (or None)."""
    from vprfuse.datasets.traverse import Traverse

    if args.whiten is not None and args.whiten_from:
        raise VprfuseError("--whiten and --whiten-from: fit a whitening on this log or apply a reference's, not both")
    if args.whiten is not None and args.whiten < 0:
        raise VprfuseError(
            f"--whiten: expected a positive dimension (or 0 for the most the log allows), got {args.whiten}"
        )
    if not args.whiten_from:
        return None
    ref = Traverse.load(args.whiten_from)
    if ref.whitening is None:
        raise VprfuseError(f"{args.whiten_from}: has no whitening (extract the reference with --whiten)")
    return ref


def _known_descriptor_length(args: argparse.Namespace, external: Any) -> int | None:
    """The length of the descriptors ``extract`` will write, where it is known before the log is read (None: from a
    descriptor topic, or a model that says only when run)."""
    from vprfuse.app.inputs import bag_settings
    from vprfuse.datasets.descriptors import get_descriptor

    if external is not None:
        return int(external.descriptors.shape[1])
    cfg = common.topics(args)
    name = bag_settings(cfg["topics"], cfg["extract"])["descriptor"]
    # a descriptor topic's length is in its messages; building an image descriptor again in read_bag is cheap
    return None if name is None else get_descriptor(name).dim


def _check_whitening_length(args: argparse.Namespace, whiten_ref: Any, length: int | None) -> None:
    """``--whiten DIM`` or ``--whiten-from REF`` against the descriptor length, before the log is read."""
    if length is None:
        return
    if whiten_ref is not None and whiten_ref.whitening.input_dim != length:
        raise VprfuseError(
            f"{args.whiten_from}: its whitening takes descriptors of length {whiten_ref.whitening.input_dim}, but "
            f"this log's are {length} long (extract both with the same descriptor)"
        )
    if args.whiten and args.whiten > length:
        raise VprfuseError(
            f"--whiten: expected at most the descriptor length, {length} (fewer if the log has fewer frames), "
            f"got {args.whiten}"
        )


def cmd_extract(args: argparse.Namespace) -> int:
    """Read the bag into ``--out`` (a traverse) and/or ``--images-out`` (frames); exit code 0."""
    if not args.out and not args.images_out:
        raise VprfuseError("extract: give --out (a traverse file), --images-out (a folder of frames) or both")
    from vprfuse.app.outputs import check_new_output

    out = common.check_out_file(args, "traverse") if args.out else None
    if args.images_out:
        check_new_output(args.images_out, args.force, inputs=common.input_paths(args))
        if not common.topics(args)["topics"].get("image"):
            raise VprfuseError("--images-out: needs --image-topic (or [topics] image in --config)")
    external = None
    if args.descriptors_from:
        from vprfuse.datasets.external import read_descriptors

        if args.descriptor or args.descriptor_topic:
            raise VprfuseError("--descriptors-from: give one source of descriptors, not also --descriptor/-topic")
        external = read_descriptors(args.descriptors_from)
    elif args.descriptor_name:
        raise VprfuseError("--descriptor-name: only with --descriptors-from")
    whiten_ref = _whitening_source(args)
    if (args.whiten is not None or whiten_ref is not None) and out is None:
        raise VprfuseError("--whiten/--whiten-from: whitened descriptors go to a traverse file; give --out")
    compute = out is not None and external is None
    if args.whiten or whiten_ref is not None:
        _check_whitening_length(args, whiten_ref, _known_descriptor_length(args, external))
    keep = bool(args.keep_images or args.images_out)
    tr = common.load_bag(args.bag, args, keep_images=keep, compute_descriptors=compute)
    if args.images_out:
        from vprfuse.datasets.external import write_frames

        write_frames(tr, args.images_out, replace_existing=args.force)
        print(f"wrote {args.images_out}: {len(tr)} frames (PNG) and frames.csv (index, stamp_ns, file)")
        if out is None:
            return 0
        if not args.keep_images:
            tr = dataclasses.replace(tr, images=None)
    if external is not None:
        from vprfuse.datasets.external import attach_descriptors

        tr = attach_descriptors(tr, external, name=args.descriptor_name)
    if args.whiten is not None or whiten_ref is not None:
        from vprfuse.datasets.whitening import whiten

        tr = whiten(tr, like=whiten_ref, dim=args.whiten or None)
    if args.tolerance:
        tr.metadata["tolerance_m"] = float(args.tolerance)
    tr.save(out)  # atomic: a pid-named temporary that a later run can sweep, then one rename
    d = "none" if tr.descriptors is None else f"{tr.descriptors.shape[1]}-d {tr.metadata.get('descriptor', '')}"
    print(f"wrote {out}: {len(tr)} frames, descriptors {d}, ground truth {'yes' if tr.gt_xyyaw is not None else 'no'}")
    return 0
