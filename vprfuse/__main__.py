"""``python -m vprfuse``: the command line."""

import sys

from vprfuse.fusion.app.cli import main

sys.exit(main())
