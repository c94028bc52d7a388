"""Session-wide settings of the test suite."""

import pytest

from tests.learning.fit_cache import session_fit_cache


@pytest.fixture(scope="session", autouse=True)
def fit_cache_of_the_session(tmp_path_factory):
    """Every test (and every notebook kernel it starts) uses one fit cache for the session, shared by
    the xdist workers and empty at its start: never the user's cache."""
    yield from session_fit_cache(tmp_path_factory)
