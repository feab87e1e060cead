"""Deprecated: moved to :mod:`vprfuse.app.inputs`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.inputs")
