"""Deprecated: moved to :mod:`vprfuse.app.demo`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.demo")
