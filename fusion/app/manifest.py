"""Deprecated: moved to :mod:`vprfuse.app.manifest`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.manifest")
