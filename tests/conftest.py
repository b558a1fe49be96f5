import os
from pathlib import Path

import pytest

# The shared test data beside the checkout (Middlebury, ROMI); tests skip with a reason where absent.
SHARED_DATA = Path(os.environ.get("PHENORIG_SHARED_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))


@pytest.fixture(autouse=True)
def _rerun_home(tmp_path_factory, monkeypatch):
    """The rerun CLI and SDK write analytics/config files: keep them out of the user's home."""
    home = tmp_path_factory.getbasetemp() / "xdg"
    monkeypatch.setenv("XDG_CONFIG_HOME", str(home / "config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(home / "data"))
    monkeypatch.setenv("RERUN_ANALYTICS", "0")
