"""Deprecated: moved to :mod:`vprfuse.app.commands.import_cmd`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.commands.import_cmd")
