"""Tests of the held-out mesh split (data_gen.shapes.holdout_split, MeshFolder pools)."""

import logging
import re

import numpy as np
import pytest
import trimesh

from data_gen import shapes
from gdc_jax.files import formats

# Golden values of the hash rule: they change only if HOLDOUT_SALT or
# HOLDOUT_PERCENT change, which must never happen (test meshes would move into training).
GOLDEN = {"spot.obj": "test", "fandisk.obj": "test", "odedstein_hammer.obj": "test",
          "suzanne.obj": "train", "stanford-bunny.obj": "train", "cow.obj": "train"}


def _write_boxes(folder, names):
  box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
  for name in names:
    (folder / name).parent.mkdir(parents=True, exist_ok=True)
    formats.write_mesh(folder / name, box.vertices, box.faces)


def test_holdout_split_is_a_fixed_function_of_the_path():
  assert {name: shapes.holdout_split(name) for name in GOLDEN} == GOLDEN
  assert shapes.holdout_split("a/b/spot.obj") == shapes.holdout_split("a/b/spot.obj")
  names = [f"mesh_{k:04d}.obj" for k in range(2000)]
  fraction = np.mean([shapes.holdout_split(n) == "test" for n in names])
  assert 0.17 < fraction < 0.23


def test_mesh_folder_pools_are_disjoint_and_stable(tmp_path):
  names = [f"m{k:02d}.off" for k in range(30)]
  _write_boxes(tmp_path, names)
  source = shapes.MeshFolder(tmp_path)
  assert source.split_rule == "hash" and source.disjoint
  assert not set(source.train_files) & set(source.test_files)
  assert sorted(source.train_files + source.test_files) == names
  assert source.test_files == [n for n in names if shapes.holdout_split(n) == "test"]
  rng = np.random.default_rng(0)
  assert {source.sample_spec(rng)["path"] for _ in range(200)} <= set(source.train_files)
  assert {source.sample_spec(rng, held_out=True)["path"] for _ in range(50)} <= set(source.test_files)
  # Adding files moves no existing file across the split.
  _write_boxes(tmp_path, ["zz_new_1.obj", "zz_new_2.obj"])
  grown = shapes.MeshFolder(tmp_path)
  assert set(source.test_files) <= set(grown.test_files)
  assert set(source.train_files) <= set(grown.train_files)
  assert grown.describe()["split_rule"] == "hash"


def test_subset_restricts_both_pools(tmp_path):
  names = [f"m{k:02d}.off" for k in range(30)]
  _write_boxes(tmp_path, names)
  full = shapes.MeshFolder(tmp_path)
  test_only = shapes.MeshFolder(tmp_path, subset="test")
  assert test_only.train_files == test_only.test_files == full.test_files
  assert shapes.MeshFolder(tmp_path, subset="train").test_files == full.train_files
  with pytest.raises(ValueError, match="subset"):
    shapes.MeshFolder(tmp_path, subset="val")


def test_folder_with_its_own_test_directories_keeps_them(tmp_path):
  _write_boxes(tmp_path, ["chair/train/chair_0001.off", "chair/test/chair_0100.off",
                          "desk/train/desk_0001.off"])
  source = shapes.MeshFolder(tmp_path)
  assert source.split_rule == "folders"
  assert source.test_files == ["chair/test/chair_0100.off"]


def test_tiny_folder_without_test_meshes_warns_and_shares_its_pool(tmp_path, caplog):
  names = [n for n in ("suzanne.obj", "cow.obj", "stanford-bunny.obj")]
  _write_boxes(tmp_path, names)
  with caplog.at_level(logging.WARNING):
    source = shapes.MeshFolder(tmp_path)
  assert "no test meshes" in caplog.text
  assert not source.disjoint and source.test_files == source.train_files == sorted(names)


def _categories(readme):
  """file name → category, from the table of ../shared/data/README.md."""
  table = {}
  for line in readme.read_text().splitlines():
    match = re.match(r"\| meshes/(\S+) \| ([^|]*) \|", line)
    if match:
      table[match.group(1)] = match.group(2).strip()
  return table


def test_shared_meshes_split(shared_meshes):
  source = shapes.MeshFolder(shared_meshes)
  files = source.train_files + source.test_files
  assert source.split_rule == "hash" and source.disjoint and len(set(files)) == len(files)
  # The split is a pure function of each path (shapes.holdout_split), so it holds whatever else
  # the folder holds; the held-out share is about HOLDOUT_PERCENT (21 of the 109 meshes of issue 13).
  assert source.test_files == [f for f in files if shapes.holdout_split(f) == "test"]
  assert abs(len(source.test_files) / len(files) - shapes.HOLDOUT_PERCENT / 100) < 0.1
  categories = _categories(shared_meshes.parent / "README.md")
  test_categories = " ".join(categories.get(f, "") for f in source.test_files)
  for kind in ("scan", "character", "CAD", "ModelNet", "animal"):
    assert kind in test_categories, f"no {kind} mesh in the held-out part"
