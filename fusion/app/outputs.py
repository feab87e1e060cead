"""Deprecated: moved to :mod:`vprfuse.app.outputs`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.outputs")
