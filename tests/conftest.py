"""Shared test fixtures: paths to the optional real data in ../shared."""

import atexit
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

# A persistent XLA compilation cache for the session: the training tests build
# fresh jitted functions for every run (same programs), and on a small CPU
# compiling dominates their time. Set before anything compiles.
_XLA_CACHE = tempfile.mkdtemp(prefix="gdc_jax_xla_cache_")
atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_heightmaps():
  path = SHARED_DATA / "heightmaps"
  if not path.is_dir():
    pytest.skip(f"{path} not present")
  return path


@pytest.fixture
def shared_meshes():
  path = SHARED_DATA / "meshes"
  if not path.is_dir():
    pytest.skip(f"{path} not present")
  return path
