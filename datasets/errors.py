"""The one exception type for a user's bad input, shared by every layer of vprfuse.

The CLI turns an :class:`InputError` into a one-line message and exit code 2; anything else is a bug.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a file, field or argument that is not what was expected.

    The message must name the file or argument, the field and what was expected, on one line.
    """
