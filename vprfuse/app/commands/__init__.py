"""The commands of ``vprfuse``, one module each: ``cmd_<name>(args)`` runs the command on the parsed arguments
and returns its exit code. :mod:`vprfuse.app.parser` builds their flags and imports a command's module only when
that command runs; what several commands share is in :mod:`vprfuse.app.commands.common`."""
