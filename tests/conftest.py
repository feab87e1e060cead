from pathlib import Path

import pytest
from hypothesis import settings

from vprfuse.datasets.public import shared_data_root

# Property tests draw the same examples on every run, so CI cannot fail on a draw a developer never saw.
settings.register_profile("vprfuse", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("vprfuse")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The public data folder; skips the test where a user's clone does not have it."""
    root = shared_data_root()
    if not root.exists():
        pytest.skip(f"shared data not found at {root} (set VPRFUSE_SHARED_DATA)")
    return root


@pytest.fixture(scope="session")
def reference_examples() -> dict:
    """The worked numbers of ../shared/spec/reference_examples.json; skips where the spec is absent."""
    import json

    path = shared_data_root().parent / "spec" / "reference_examples.json"
    if not path.exists():
        pytest.skip(f"reference examples not found at {path}")
    return json.loads(path.read_text())
