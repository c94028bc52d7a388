"""A fit cache for the tests that train the experiments' models: empty at the start of the session,
shared by the pytest-xdist workers (so a model one worker trains, another loads instead of training
it again), never the user's cache."""

import os

import pytest

from mfpc_casadi.learning import cache


def session_fit_cache(tmp_path_factory):
    """Point the fit cache at the session's folder (shared by the xdist workers) for a module's tests.

    Use it as the body of a module-scoped fixture (``yield from session_fit_cache(tmp_path_factory)``).
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # each worker's folder lies in the session's one
        root = root.parent
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(cache.CACHE_ENV, str(root / "fit-cache"))
        yield root / "fit-cache"
