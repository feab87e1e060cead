"""``python -m vprfuse``: the command line."""

import sys

from vprfuse.app.cli import main

sys.exit(main())
