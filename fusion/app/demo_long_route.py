"""Deprecated: moved to :mod:`vprfuse.app.demo_long_route`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.demo_long_route")
