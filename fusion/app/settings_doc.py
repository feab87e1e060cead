"""Deprecated: moved to :mod:`vprfuse.app.settings_doc`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.settings_doc")
