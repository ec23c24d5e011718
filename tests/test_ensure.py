"""data_gen.ensure: the one place a run's procedural dataset is made (once)."""

from pathlib import Path

from data_gen import ensure
from experiments.configs import ablation_micro
from gdc_jax.files import formats


def _micro_config(**overrides):
  config = ablation_micro.get_config()
  config.generate_resolution = 32
  config.progress_bar = False
  for key, value in overrides.items():
    setattr(config, key, value)
  return config


def test_a_given_dataset_dir_is_used_as_is(tmp_path):
  config = _micro_config(dataset_dir=str(tmp_path / "mine"))
  assert ensure.ensure_dataset(config, tmp_path / "dataset") == tmp_path / "mine"
  assert not (tmp_path / "dataset").exists()


def test_generates_a_dataset_with_data_gen_once(tmp_path, monkeypatch):
  config = _micro_config()
  dataset = ensure.ensure_dataset(config, tmp_path / "dataset")
  assert dataset == tmp_path / "dataset"
  splits = {s["split"] for s in formats.read_json(dataset / "manifest.json")["samples"]}
  assert splits == {"train", "val", "test"}
  monkeypatch.setattr(ensure, "_generate", lambda *a: (_ for _ in ()).throw(AssertionError))
  assert ensure.ensure_dataset(config, tmp_path / "dataset") == dataset  # made once


def test_mesh_dir_setting_makes_parts_under_one_manifest(tmp_path, monkeypatch):
  made = []
  monkeypatch.setattr(ensure.dataset_lib, "generate_dataset",
                      lambda gen, out, **kw: made.append((Path(out).name, gen.mesh_dir,
                                                          gen.skip_bad_meshes)))
  monkeypatch.setattr(ensure.dataset_lib, "combine_datasets",
                      lambda out, parts: made.append(("combined", tuple(parts))))
  meshes = tmp_path / "meshes"
  meshes.mkdir()
  ensure.ensure_dataset(_micro_config(generate_mesh_dir=str(meshes)), tmp_path / "data")
  assert made == [("procedural", None, False), ("meshes", str(meshes.resolve()), True),
                  ("combined", ("procedural", "meshes"))]
  made.clear()
  ensure.ensure_dataset(_micro_config(generate_mesh_dir=str(tmp_path / "absent")),
                        tmp_path / "data2")
  assert made == [("procedural", None, False), ("combined", ("procedural",))]


def test_gen_config_reads_the_generate_fields():
  gen = ensure.gen_config(_micro_config())
  assert (gen.num_scenes, gen.views, gen.resolution, gen.test_scenes, gen.seed) == (5, 1, 32, 1, 0)


def test_impossible_generation_configs_fail_before_anything_is_made(tmp_path):
  import pytest  # pylint: disable=g-import-not-at-top
  from gdc_jax import errors  # pylint: disable=g-import-not-at-top

  for overrides, message in ((dict(eval_crop=64), "eval_crop = 64 is larger than "
                              "config.generate_resolution = 32"),
                             (dict(generate_scenes=0), "num_scenes = 0"),
                             (dict(generate_height_maps=2, generate_height_resolution=16),
                              "eval_crop = 32 is larger than config.generate_height_resolution")):
    with pytest.raises(errors.ConfigError, match=message):
      ensure.ensure_dataset(_micro_config(**overrides), tmp_path / "dataset")
    assert not (tmp_path / "dataset").exists()


def test_height_maps_are_a_part_beside_the_rendered_scenes(tmp_path):
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top

  config = _micro_config(generate_height_maps=3, generate_height_resolution=48,
                         generate_height_families="fbm,panels")
  target = ensure.ensure_dataset(config, tmp_path / "dataset")
  manifest = formats.read_json(target / "manifest.json")
  assert manifest["parts"] == ["procedural", "heights"]
  heights = [s for s in manifest["samples"] if s["id"].startswith("heights/")]
  assert [s["split"] for s in heights] == ["train", "train", "val", "test"]
  loaded = datasets.load_manifest(target)
  assert {datasets.read_sample(s)[0].shape for s in loaded.samples} == {(32, 32), (48, 48)}
