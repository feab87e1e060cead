"""Deprecated: moved to :mod:`vprfuse.app.configfile`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.configfile")
