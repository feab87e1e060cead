"""Deprecated: the application moved to :mod:`vprfuse.app`; this old path is kept for one release.

``vprfuse.fusion.app`` and each of its old modules (``vprfuse.fusion.app.cli``, ``.outputs``, ...) warn with a
:class:`DeprecationWarning` naming the new path and then are the new module itself (see :func:`vprfuse._lazy.moved`).
"""

import os

from vprfuse._lazy import moved

moved(__name__, "vprfuse.app", folder=os.path.dirname(__file__))
