"""Data pipeline: manifest validation, patches, determinism, resume, process split."""

import itertools

import numpy as np
import pytest

from gdc_jax.files import datasets
from gdc_jax.training import data
from gdc_jax.files import formats

import tiny_dataset


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
  return tiny_dataset.make_dataset(tmp_path_factory.mktemp("dataset"))


@pytest.fixture(scope="module")
def manifest(dataset_dir):
  return datasets.load_manifest(dataset_dir)


def _config(dataset_dir, **overrides):
  return tiny_dataset.micro_config(dataset_dir, **overrides)


def _take(manifest, config, n, **kwargs):
  return list(itertools.islice(data.train_batches(manifest, config, **kwargs), n))


def test_manifest_is_read(manifest):
  assert manifest.resolution == 64
  assert [s.split for s in manifest.samples].count("train") == 4
  assert len(manifest.split("val")) == 2
  assert manifest.split("val")[0].height.is_file()


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(format="other/2"), "'format'"),
    (lambda m: m.update(resolution="64"), "'resolution'"),
    (lambda m: m.update(samples=[]), "'samples'"),
    (lambda m: m["samples"][1].pop("split"), "samples[1] has no field 'split'"),
    (lambda m: m["samples"][2].update(split="training"), "samples[2].split"),
    (lambda m: m["samples"][0].update(mask="samples/nowhere.png"), "samples[0].mask"),
    (lambda m: m["samples"][3].update(id=m["samples"][0]["id"]), "appears twice"),
])
def test_manifest_errors_name_the_field(dataset_dir, tmp_path, edit, message):
  record = formats.read_json(dataset_dir / datasets.MANIFEST)
  edit(record)
  (tmp_path / "samples").symlink_to(dataset_dir / "samples")
  formats.write_json(tmp_path / datasets.MANIFEST, record)
  with pytest.raises(datasets.DatasetError, match=None) as info:
    datasets.load_manifest(tmp_path)
  assert message in str(info.value)
  assert str(tmp_path / datasets.MANIFEST) in str(info.value)


def test_missing_manifest_says_how_to_make_one(tmp_path):
  with pytest.raises(datasets.DatasetError, match="data_gen"):
    datasets.load_manifest(tmp_path)


def test_batches_are_quantized_patches(manifest, dataset_dir):
  config = _config(dataset_dir)
  (batch,) = _take(manifest, config, 1)
  assert set(batch) == {"gray", "truth", "mask"}
  for value in batch.values():
    assert value.shape == (config.batch, config.patch, config.patch, 1)
    assert value.dtype == np.float32
  np.testing.assert_array_equal(batch["gray"], np.clip(np.round(batch["truth"]), 0, 255))
  assert batch["truth"].min() >= 0.0 and batch["truth"].max() <= 255.0
  assert np.abs(batch["truth"] - batch["gray"]).max() <= 0.5
  assert set(np.unique(batch["mask"])) <= {0.0, 1.0}


def test_unaugmented_patch_is_a_crop_of_the_height_map(manifest, dataset_dir):
  config = _config(dataset_dir, augment_flips=False, augment_rotations=False,
                   height_scale_min=1.0, height_scale_max=1.0, height_offset_max=0.0)
  source = data.ImageSource(manifest.split("train"))
  options = data.PatchOptions.from_config(config)
  patch = data.make_patch(source, options, seed=3, index=5)["truth"][..., 0]
  heights = [datasets.read_sample(s)[0] for s in manifest.split("train")]
  p = config.patch
  found = any(np.array_equal(h[i:i + p, j:j + p], patch)
              for h in heights for i in range(65 - p) for j in range(65 - p))
  assert found


def test_augmentation_scales_and_offsets_heights(manifest, dataset_dir):
  config = _config(dataset_dir, height_scale_min=0.5, height_scale_max=0.5, height_offset_max=0.0,
                   mask_fraction=1.0)
  plain = _config(dataset_dir, height_scale_min=1.0, height_scale_max=1.0, height_offset_max=0.0,
                  mask_fraction=1.0)
  scaled, = _take(manifest, config, 1)
  unscaled, = _take(manifest, plain, 1)
  # Same crops and rotations (the scale draw does not shift the random stream).
  np.testing.assert_allclose(scaled["truth"], 0.5 * unscaled["truth"], rtol=1e-6)


def test_same_seed_same_batches_and_other_seed_differs(manifest, dataset_dir):
  config = _config(dataset_dir)
  first, again = _take(manifest, config, 3), _take(manifest, config, 3)
  for a, b in zip(first, again):
    for key in a:
      np.testing.assert_array_equal(a[key], b[key])
  other = _take(manifest, _config(dataset_dir, seed=1), 1)[0]
  assert not np.array_equal(other["truth"], first[0]["truth"])


def test_resume_from_a_step_reads_the_same_batches(manifest, dataset_dir):
  config = _config(dataset_dir)
  full = _take(manifest, config, 5)
  resumed = _take(manifest, config, 2, start_step=3)
  for a, b in zip(full[3:], resumed):
    np.testing.assert_array_equal(a["truth"], b["truth"])
    np.testing.assert_array_equal(a["mask"], b["mask"])


def test_processes_read_disjoint_slices_of_the_global_batch(manifest, dataset_dir):
  config = _config(dataset_dir)
  (whole,) = _take(manifest, config, 1, start_step=2)
  parts = [_take(manifest, config, 1, start_step=2, process_index=i, process_count=2)[0]
           for i in range(2)]
  assert parts[0]["truth"].shape[0] == config.batch // 2
  np.testing.assert_array_equal(np.concatenate([p["truth"] for p in parts]), whole["truth"])


def test_patches_favour_relief_pixels(tmp_path):
  # A small relief (disc of radius 0.3·64 ≈ 28 % of the image) seen through 12 px patches.
  root = tiny_dataset.make_dataset(tmp_path, splits=("train", "val"))
  manifest = datasets.load_manifest(root)
  coverage = {}
  for fraction in (0.0, 1.0):
    config = _config(root, patch=12, batch=16, mask_fraction=fraction)
    batches = _take(manifest, config, 4)
    masks = np.concatenate([b["mask"] for b in batches])
    coverage[fraction] = masks.mean()
    if fraction == 1.0:  # Every patch holds at least one relief pixel.
      assert masks.reshape(masks.shape[0], -1).max(axis=1).min() == 1.0
  assert coverage[1.0] > 0.75 > 0.45 > coverage[0.0]


def test_eval_set_is_fixed_crops_of_the_val_split(manifest):
  first = data.eval_set(manifest, "val", crop=32)
  again = data.eval_set(manifest, "val", crop=32)
  assert first["ids"] == [s.id for s in manifest.split("val")]
  assert first["gray"].shape == (2, 32, 32, 1)
  np.testing.assert_array_equal(first["truth"], again["truth"])
  np.testing.assert_array_equal(first["gray"], np.round(first["truth"]))
  whole = data.eval_set(manifest, "val", crop=None, max_images=1)
  assert whole["truth"].shape == (1, 64, 64, 1)


def test_too_large_patch_is_a_clear_error(manifest, dataset_dir):
  config = _config(dataset_dir, patch=80)
  with pytest.raises(datasets.DatasetError, match="larger than the image"):
    _take(manifest, config, 1)


def test_eval_set_uses_the_evaluation_loader(manifest, dataset_dir):
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top

  stacked = data.eval_set(manifest, "val", crop=32)
  images = datasets.load_split(dataset_dir, "val", 32, "center")
  assert stacked["ids"] == [im.name for im in images]
  for key in ("gray", "truth", "mask"):
    np.testing.assert_array_equal(stacked[key][..., 0],
                                  np.stack([getattr(im, key) for im in images]))


def test_too_large_eval_crop_is_a_clear_error(manifest):
  with pytest.raises(datasets.DatasetError, match="eval crop 80 is larger than the image"):
    data.eval_set(manifest, "val", crop=80)


def test_patches_and_eval_crops_span_images_of_different_sizes(tmp_path):
  # A combined dataset (data_gen.dataset.combine_datasets) may mix resolutions, e.g. 32² and 64².
  samples = []
  for part, resolution in (("small", 32), ("large", 64)):
    tiny_dataset.make_dataset(tmp_path / part, resolution=resolution, splits=("train", "val"),
                              seed=resolution)
    for s in formats.read_json(tmp_path / part / "manifest.json")["samples"]:
      samples.append(dict(s, id=f"{part}/{s['id']}",
                          **{k: f"{part}/{s[k]}" for k in ("height", "gray", "mask", "record")}))
  formats.write_json(tmp_path / "manifest.json", {"format": datasets.MANIFEST_FORMAT, "resolution": 64,
                                             "samples": samples})
  manifest = datasets.load_manifest(tmp_path)
  config = _config(tmp_path, patch=24, batch=8, patches_per_image=1)
  source = data.ImageSource(manifest.split("train"))
  seen = {data.make_patch(source, data.PatchOptions.from_config(config), 0, k)["gray"].shape
          for k in range(16)}
  assert seen == {(24, 24, 1)}
  batch = _take(manifest, config, 1)[0]
  assert batch["gray"].shape == (8, 24, 24, 1) and np.isfinite(batch["truth"]).all()
  images = {int(_rng_image(config, k)) for k in range(16)}
  assert images == {0, 1}  # both sizes are drawn
  crops = data.eval_set(manifest, "val", crop=32)
  assert crops["gray"].shape == (2, 32, 32, 1)
  with pytest.raises(datasets.DatasetError, match="differ in size"):
    data.eval_set(manifest, "val", crop=None)


def _rng_image(config, index):
  """The image index make_patch draws for patch `index` (its first random number)."""
  return data._rng(config.seed, 0, index // config.patches_per_image).integers(2)  # pylint: disable=protected-access


class _Ids:
  """A stand-in source: only the sample ids (what draw_image reads) and the count."""

  def __init__(self, ids):
    self.samples = tuple(datasets.Sample(i, 0, 0, "train", *(None,) * 4) for i in ids)

  def __len__(self):
    return len(self.samples)


def test_sample_by_part_gives_every_part_the_same_share(dataset_dir):
  source = _Ids(["big/a"] + [f"small/{k}" for k in range(8)])  # 1 image beside 8
  shares = {}
  for sample_by in data.SAMPLE_BY:
    options = data.PatchOptions.from_config(_config(dataset_dir, sample_by=sample_by))
    drawn = [data.draw_image(source, options, data._rng(0, 0, k)) for k in range(2000)]  # pylint: disable=protected-access
    shares[sample_by] = np.mean(np.array(drawn) == 0)
    if sample_by == "image":  # the stream of every run before the option: unchanged
      assert drawn[:50] == [int(data._rng(0, 0, k).integers(9)) for k in range(50)]  # pylint: disable=protected-access
  assert shares["image"] == pytest.approx(1 / 9, abs=0.03)
  assert shares["part"] == pytest.approx(1 / 2, abs=0.04)
  with pytest.raises(ValueError, match="sample_by 'scene'"):
    data.PatchOptions.from_config(_config(dataset_dir, sample_by="scene"))
