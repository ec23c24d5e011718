"""Shared test fixtures: paths to the optional real data in ../shared."""

from pathlib import Path

import pytest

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
