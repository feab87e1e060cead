"""Deprecated: moved to :mod:`vprfuse.app.result_bag`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.result_bag")
