"""The packed training format: same patches as the EXR loader, atomic, stale and damage named."""

import itertools
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gdc_jax.files import datasets
from gdc_jax.training import data
from gdc_jax.files import formats
from gdc_jax.training import patch_store

import tiny_dataset

REPO = Path(__file__).resolve().parents[1]


def _mixed_dataset(root: Path) -> Path:
  """A dataset of 32² and 64² images (one manifest), as data_gen.dataset.combine_datasets makes."""
  samples = []
  for part, resolution, splits in (("small", 32, ("train", "train", "val")),
                                   ("large", 64, ("train", "train", "val"))):
    tiny_dataset.make_dataset(root / part, resolution=resolution, splits=splits, seed=resolution)
    for s in formats.read_json(root / part / "manifest.json")["samples"]:
      samples.append(dict(s, id=f"{part}/{s['id']}",
                          **{k: f"{part}/{s[k]}" for k in ("height", "gray", "mask", "record")}))
  formats.write_json(root / "manifest.json", {"format": datasets.MANIFEST_FORMAT, "resolution": 64,
                                         "samples": samples})
  return root


@pytest.fixture(scope="module")
def exr_and_packed(tmp_path_factory):
  """(EXR-only dataset, the same dataset packed in chunks of about two images)."""
  exr = _mixed_dataset(tmp_path_factory.mktemp("exr"))
  packed = tmp_path_factory.mktemp("packed") / "ds"
  shutil.copytree(exr, packed)
  patch_store.pack_dataset(packed, chunk_bytes=2 * 32 * 32 * 4)
  return exr, packed


def _batches(dataset_dir, n, **overrides):
  config = tiny_dataset.micro_config(dataset_dir, patch=24, batch=4, **overrides)
  return list(itertools.islice(data.train_batches(datasets.load_manifest(dataset_dir), config), n))


def test_packed_loader_gives_the_same_patches_as_the_exr_loader(exr_and_packed):
  exr, packed = exr_and_packed
  index = patch_store.read_index(packed / "packed")
  assert len(index["chunks"]) > 1 and len(index["samples"]) == 6  # images of both sides share chunks
  manifest = datasets.load_manifest(packed)
  assert isinstance(data.open_source(manifest, manifest.split("train")), patch_store.PackedSource)
  assert isinstance(data.open_source(datasets.load_manifest(exr), manifest.split("train")),
                    data.ImageSource)
  for overrides in ({}, {"patches_per_image": 3, "mask_fraction": 0.5, "seed": 7}):
    want, got = _batches(exr, 6, **overrides), _batches(packed, 6, **overrides)
    for a, b in zip(want, got, strict=True):
      for key in ("gray", "truth", "mask"):
        np.testing.assert_array_equal(a[key], b[key])
        assert type(b[key]) is np.ndarray and b[key].dtype == np.float32
  # The arrays themselves: same values, read through maps of the one image.
  exr_source = data.ImageSource(manifest.split("train"))
  packed_source = patch_store.PackedSource(packed, manifest.split("train"))
  for i in range(len(exr_source)):
    for a, b in zip(exr_source[i], packed_source[i], strict=True):
      np.testing.assert_array_equal(a, b)
    assert all(not a.flags.owndata and not a.flags.writeable for a in packed_source[i])  # maps


def test_a_process_split_reads_the_same_from_both_forms(exr_and_packed):
  exr, packed = exr_and_packed
  for process_index in range(2):
    kwargs = dict(process_index=process_index, process_count=2, start_step=3)
    config = tiny_dataset.micro_config(exr, patch=24, batch=4)
    want = next(data.train_batches(datasets.load_manifest(exr), config, **kwargs))
    got = next(data.train_batches(datasets.load_manifest(packed), config, **kwargs))
    np.testing.assert_array_equal(want["truth"], got["truth"])


def test_a_stale_or_damaged_packed_form_is_named(exr_and_packed, tmp_path):
  _, packed = exr_and_packed
  copy = tmp_path / "ds"
  shutil.copytree(packed, copy)
  manifest = datasets.load_manifest(copy)
  # The manifest changed after packing (a sample removed): refused, with the command.
  record = formats.read_json(copy / "manifest.json")
  formats.write_json(copy / "manifest.json", dict(record, samples=record["samples"][1:]))
  with pytest.raises(datasets.DatasetError, match=r"index\.json: packed from another manifest\.json "
                     r"\(stale\); pack it again: python -m data_gen\.pack"):
    data.train_batches(datasets.load_manifest(copy), tiny_dataset.micro_config(copy))
  formats.write_json(copy / "manifest.json", record)
  chunk = copy / "packed" / patch_store.chunk_file("chunk-00001", "height")
  chunk.write_bytes(chunk.read_bytes()[:-4])
  with pytest.raises(datasets.DatasetError, match=r"chunk-00001\.height\.npy: truncated \(\d+ bytes"):
    patch_store.PackedSource(copy, manifest.split("train"))
  chunk.unlink()
  with pytest.raises(datasets.DatasetError, match=r"chunk-00001\.height\.npy: not a readable \.npy"):
    patch_store.PackedSource(copy, manifest.split("train"))
  other = datasets.Sample(id="nope", scene=0, view=0, split="train", height=copy, gray=copy, mask=copy,
                      record=copy)
  with pytest.raises(datasets.DatasetError, match=r"samples\['nope'\] is missing"):
    patch_store.PackedSource(copy, [other])


def test_a_failed_pack_leaves_the_earlier_packed_form(exr_and_packed, tmp_path):
  _, packed = exr_and_packed
  copy = tmp_path / "ds"
  shutil.copytree(packed, copy)
  before = {p.name: p.read_bytes() for p in (copy / "packed").iterdir()}

  def images():
    yield "a", np.zeros((8, 8), np.float32), np.ones((8, 8), bool)
    raise RuntimeError("killed")

  with pytest.raises(RuntimeError, match="killed"):
    patch_store.write_packed(copy, images(), chunk_bytes=64)
  assert {p.name: p.read_bytes() for p in (copy / "packed").iterdir()} == before
  assert sorted(p.name for p in copy.iterdir()) == sorted(p.name for p in packed.iterdir())


def test_pack_main_writes_the_packed_form(tmp_path):
  root = tiny_dataset.make_dataset(tmp_path / "ds", resolution=32, splits=("train", "val"))
  proc = subprocess.run([sys.executable, "-m", "data_gen.pack", str(root)], cwd=REPO,
                        capture_output=True, text=True, timeout=120,
                        env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert proc.stdout.strip().endswith("2 samples in 1 chunks")
  assert patch_store.has_packed(root)
  proc = subprocess.run([sys.executable, "-m", "data_gen.pack", str(tmp_path / "none")], cwd=REPO,
                        capture_output=True, text=True, timeout=120)
  assert proc.returncode == 1 and "no dataset manifest here" in proc.stderr
