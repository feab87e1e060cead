"""Deprecated: moved to :mod:`vprfuse.app.plots`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.plots")
