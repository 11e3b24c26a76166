"""Suite-wide fixtures.

Every XLA CPU executable keeps its machine code in memory mappings of the process; the
whole suite compiles a few thousand programs in one process, and past the kernel's
``vm.max_map_count`` (65,530 by default) the next compilation crashes with a segmentation
fault. Clearing JAX's caches after each test module releases the executables of the
modules before (measured: the map count stays bounded instead of growing past the limit).
"""
import gc

import jax
import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()
