"""The application: the ``vprfuse`` command line, the demo, the sweep, input loading, file outputs and figures.

It may use every layer of the library (:mod:`vprfuse.datasets`, :mod:`vprfuse.integrity`, :mod:`vprfuse.fusion`);
none of them imports it. The command line is :mod:`vprfuse.app.cli` (``main``) over :mod:`vprfuse.app.parser`,
:mod:`vprfuse.app.process` and one module per command in :mod:`vprfuse.app.commands`.
"""
