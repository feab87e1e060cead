"""Deprecated: moved to :mod:`vprfuse.app.policy_choice`."""

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app.policy_choice")
