"""Data in: bag logs, traverses, image descriptors, synthetic worlds and loaders for public data."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from vprfuse._lazy import lazy_exports, refuse_bare_import

refuse_bare_import(__name__, "vprfuse.datasets", os.path.dirname(__file__))

_EXPORTS = {
    "Traverse": "vprfuse.datasets.traverse",
    "path_length_m": "vprfuse.datasets.traverse",
    "MatchedLog": "vprfuse.datasets.matched_log",
    "read_matched_log": "vprfuse.datasets.matched_log",
    "write_matched_log": "vprfuse.datasets.matched_log",
    "IMPORTERS": "vprfuse.datasets.importers",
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

if TYPE_CHECKING:  # the names for type checkers and IDEs; at run time they load on first use
    from vprfuse.datasets.bags import BagInfo as BagInfo
    from vprfuse.datasets.bags import BagTopics as BagTopics
    from vprfuse.datasets.bags import PartialReadWarning as PartialReadWarning
    from vprfuse.datasets.bags import inspect as inspect
    from vprfuse.datasets.bags import iter_messages as iter_messages
    from vprfuse.datasets.bags import open_writer as open_writer
    from vprfuse.datasets.bags import read_poses as read_poses
    from vprfuse.datasets.bags import read_traverse as read_traverse
    from vprfuse.datasets.bags import write_bag as write_bag
    from vprfuse.datasets.cnn import CNNDescriptor as CNNDescriptor
    from vprfuse.datasets.descriptors import ImageDescriptor as ImageDescriptor
    from vprfuse.datasets.descriptors import TorchDescriptor as TorchDescriptor
    from vprfuse.datasets.descriptors import available_descriptors as available_descriptors
    from vprfuse.datasets.descriptors import get_descriptor as get_descriptor
    from vprfuse.datasets.descriptors import register_descriptor as register_descriptor
    from vprfuse.datasets.external import attach_descriptors as attach_descriptors
    from vprfuse.datasets.external import read_descriptors as read_descriptors
    from vprfuse.datasets.external import write_frames as write_frames
    from vprfuse.datasets.importers import IMPORTERS as IMPORTERS
    from vprfuse.datasets.matched_log import MatchedLog as MatchedLog
    from vprfuse.datasets.matched_log import read_matched_log as read_matched_log
    from vprfuse.datasets.matched_log import write_matched_log as write_matched_log
    from vprfuse.datasets.public import load_nordland_pair as load_nordland_pair
    from vprfuse.datasets.public import load_spedtest as load_spedtest
    from vprfuse.datasets.public import shared_data_root as shared_data_root
    from vprfuse.datasets.public import spedtest_techniques as spedtest_techniques
    from vprfuse.datasets.synthetic import PRESETS as PRESETS
    from vprfuse.datasets.synthetic import TraversePair as TraversePair
    from vprfuse.datasets.synthetic import make_pair as make_pair
    from vprfuse.datasets.synthetic import make_route as make_route
    from vprfuse.datasets.synthetic import preset_spec as preset_spec
    from vprfuse.datasets.synthetic import simulate_wheel_odometry as simulate_wheel_odometry
    from vprfuse.datasets.synthetic import write_world as write_world
    from vprfuse.datasets.traverse import Traverse as Traverse
    from vprfuse.datasets.traverse import path_length_m as path_length_m
    from vprfuse.datasets.whitening import PCAWhitening as PCAWhitening
    from vprfuse.datasets.whitening import whiten as whiten

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
