"""Deprecated: moved to :mod:`vprfuse.app.cli`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.cli")
