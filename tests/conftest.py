"""Test-session set-up shared by every test module."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _navbench_cache_dir(tmp_path_factory):
    """One truth cache for the whole session, outside the user's home: each scenario's truth is generated once."""
    mp = pytest.MonkeyPatch()
    mp.setenv("NAVBENCH_CACHE_DIR", str(tmp_path_factory.mktemp("navbench-cache")))
    yield
    mp.undo()
