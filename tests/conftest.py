"""Shared fixtures."""

import pytest

from model.core.tables import clear_memory_cache


@pytest.fixture(scope="module")
def fresh_table_cache(tmp_path_factory):
    """An empty disk cache and empty in-memory caches for one test module, so tables left by
    older code or by other modules cannot affect it."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CONEFMU_CACHE_DIR", str(tmp_path_factory.mktemp("conefmu-cache")))
        mp.delenv("CONEFMU_NO_DISK_CACHE", raising=False)
        clear_memory_cache()
        yield
        clear_memory_cache()
