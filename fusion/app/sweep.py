"""Deprecated: moved to :mod:`vprfuse.app.sweep`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.sweep")
