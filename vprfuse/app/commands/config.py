"""``vprfuse config``: every localizer setting with its default (or a ``--config`` file's value) and meaning."""

from __future__ import annotations

import argparse

from vprfuse.app.commands import common


def cmd_config(args: argparse.Namespace) -> int:
    """Print every localizer setting (the defaults, or a ``--config`` file's over them) as TOML; 0."""
    from vprfuse.app.settings_doc import settings_document

    print(settings_document(common.localizer_config(args), source=args.config), end="")
    return 0
