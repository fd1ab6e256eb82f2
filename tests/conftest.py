import os
import shutil
import sys
import tempfile

import pytest

# Tests import the project's packages from the repository root.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from sim.backend import OFFLINE_CACHE_BYTES, end_taichi  # noqa: E402
from sim.runner import CACHE_ENV  # noqa: E402
from sim.simulator import SERIAL_ENV  # noqa: E402

# One launch a step in every test but the bitwise ones (tests/test_bitwise.py): each kernel then
# compiles in one variant, not two (the JIT is what makes the suite slow), and test_bitwise.py
# shows the serial path gives the same bits. Subprocesses (main.py) inherit it.
os.environ[SERIAL_ENV] = "0"
# Taichi trims its offline cache to this size at every ti.init; a test's plain ti.init would
# otherwise trim the shared cache to Taichi's 100 MB default when pytest runs without the
# Makefile (2026-12-21: about 40 % of the kernels gone, 35 min of compiling them again).
os.environ.setdefault("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES", str(OFFLINE_CACHE_BYTES))


def pytest_configure(config):
    config.addinivalue_line("markers", "fast: the fast tier (make test-fast): hierarchy, precompute, scene "
                                       "validation, a short run per element order")


@pytest.fixture(scope="session", autouse=True)
def session_cache_dir():
    """Every run of the session, main.py in a subprocess included, caches its precomputed
    constants in one temporary folder: never in the project's .cache, whose entries could be
    stale or belong to someone's experiments. Shared, so the scene tests still hit it."""
    folder = tempfile.mkdtemp(prefix="adaptive-fem-test-cache-")
    previous = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = folder
    yield folder
    if previous is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = previous
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module", autouse=True)
def taichi_program_per_module():
    """Each test module starts a Taichi program of its own; the tests within it share theirs
    where they ask for the same one (sim.backend.init_taichi keeps it, and its built kernels).
    A program kept across modules left GGUI drawing nothing in tests/test_render.py after
    tests/test_multirate.py and tests/test_quadratic.py had shared an f64 program (cause not
    found)."""
    end_taichi()
    yield
