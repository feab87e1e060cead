"""Data in: bag logs, traverses, image descriptors, synthetic worlds and loaders for public data."""

from __future__ import annotations

import os

from vprfuse._lazy import lazy_exports, refuse_bare_import

refuse_bare_import(__name__, "vprfuse.datasets", os.path.dirname(__file__))

_EXPORTS = {
    "Traverse": "vprfuse.datasets.traverse",
    "path_length_m": "vprfuse.datasets.traverse",
    "BagInfo": "vprfuse.datasets.bags",
    "inspect": "vprfuse.datasets.bags",
    "iter_messages": "vprfuse.datasets.bags",
    "read_poses": "vprfuse.datasets.bags",
    "read_traverse": "vprfuse.datasets.bags",
    "write_bag": "vprfuse.datasets.bags",
    "BagTopics": "vprfuse.datasets.bags",
    "open_writer": "vprfuse.datasets.bags",
    "PartialReadWarning": "vprfuse.datasets.bags",
    "ImageDescriptor": "vprfuse.datasets.descriptors",
    "TorchDescriptor": "vprfuse.datasets.descriptors",
    "available_descriptors": "vprfuse.datasets.descriptors",
    "get_descriptor": "vprfuse.datasets.descriptors",
    "register_descriptor": "vprfuse.datasets.descriptors",
    "CNNDescriptor": "vprfuse.datasets.cnn",
    "PCAWhitening": "vprfuse.datasets.whitening",
    "whiten": "vprfuse.datasets.whitening",
    "read_descriptors": "vprfuse.datasets.external",
    "attach_descriptors": "vprfuse.datasets.external",
    "write_frames": "vprfuse.datasets.external",
    "PRESETS": "vprfuse.datasets.synthetic",
    "TraversePair": "vprfuse.datasets.synthetic",
    "make_pair": "vprfuse.datasets.synthetic",
    "make_route": "vprfuse.datasets.synthetic",
    "preset_spec": "vprfuse.datasets.synthetic",
    "simulate_wheel_odometry": "vprfuse.datasets.synthetic",
    "write_world": "vprfuse.datasets.synthetic",
    "load_nordland_pair": "vprfuse.datasets.public",
    "load_spedtest": "vprfuse.datasets.public",
    "shared_data_root": "vprfuse.datasets.public",
    "spedtest_techniques": "vprfuse.datasets.public",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
