"""Model directories: round trip, workdir lookup, architecture mismatch."""

import json

import jax
import numpy as np
import pytest

from gdc_jax.restoration import checkpoint
from gdc_jax.restoration import model_folder
from gdc_jax.core import models


def _save(path, cfg, seed=0):
  params = models.init_params(models.make_model(cfg), jax.random.key(seed))
  checkpoint.save_model(path, params, cfg, {"loss": "normal"})
  return params


def test_round_trip_and_overwrite(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / "m", cfg, seed=0)
  params = _save(tmp_path / "m", cfg, seed=1)  # overwrite in place
  loaded, loaded_cfg, meta = checkpoint.read_model(tmp_path / "m")
  assert loaded_cfg == cfg and meta == {"loss": "normal"}
  for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(loaded)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_workdir_with_best_model(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / model_folder.BEST_MODEL_DIR, cfg)
  _, loaded_cfg, _ = checkpoint.read_model(tmp_path)
  assert loaded_cfg == cfg


def test_missing_and_mismatched(tmp_path):
  with pytest.raises(model_folder.CheckpointError, match="not a gdc_jax model directory"):
    checkpoint.read_model(tmp_path)
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / "m", cfg)
  with pytest.raises(model_folder.CheckpointError, match="differs from the expected"):
    checkpoint.read_model(tmp_path / "m", expect=models.ModelConfig(width=8, depth=1))
  record = json.loads((tmp_path / "m" / "model.json").read_text())
  record["model"]["width"] = 8
  (tmp_path / "m" / "model.json").write_text(json.dumps(record))
  with pytest.raises(model_folder.CheckpointError, match="do not fit|do not match"):
    checkpoint.read_model(tmp_path / "m")


@pytest.mark.parametrize("field,value,reason", [
    ("input_scale", float("nan"), "must be a finite number, got nan"),
    ("depth", "2", "must be a whole number, got '2'"),
    ("bounded", 1, "must be true or false"),
    ("colour", 3, "unknown field model.colour"),
])
def test_bad_model_json_fields_are_named(tmp_path, field, value, reason):
  _save(tmp_path / "m", models.ModelConfig(width=4, depth=1))
  record = json.loads((tmp_path / "m" / "model.json").read_text())
  record["model"][field] = value
  (tmp_path / "m" / "model.json").write_text(json.dumps(record))
  with pytest.raises(model_folder.CheckpointError) as info:
    checkpoint.read_model(tmp_path / "m")
  assert str(info.value).startswith(f"{tmp_path / 'm' / 'model.json'}: ") and reason in str(info.value)


@pytest.mark.parametrize("damage", ["truncate", "delete"])
def test_corrupt_params_are_not_an_architecture_mismatch(tmp_path, damage):
  _save(tmp_path / "m", models.ModelConfig(width=4, depth=1))
  metadata = tmp_path / "m" / "params" / "_METADATA"
  if damage == "truncate":
    metadata.write_bytes(metadata.read_bytes()[:100])
  else:
    metadata.unlink()
  with pytest.raises(model_folder.CheckpointError, match="missing or corrupt") as info:
    checkpoint.read_model(tmp_path / "m")
  assert "do not fit" not in str(info.value)


def test_non_finite_params_are_refused(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  params = models.init_params(models.make_model(cfg), jax.random.key(0))
  params = jax.tree_util.tree_map(lambda x: x * np.nan, params)
  checkpoint.save_model(tmp_path / "m", params, cfg)
  with pytest.raises(model_folder.CheckpointError, match="NaN or Inf"):
    checkpoint.read_model(tmp_path / "m")


# ----------------------------------------------------------------------------
# The architecture is recorded with the params too (issue 25, section 9)


def _edit_model_json(folder, **fields):
  record = json.loads((folder / "model.json").read_text())
  record["model"].update(fields)
  (folder / "model.json").write_text(json.dumps(record))


def test_model_json_edited_to_another_architecture_of_the_same_shapes_is_refused(tmp_path):
  cfg = models.ModelConfig(width=4, depth=2)
  _save(tmp_path / "m", cfg)
  before = sorted(p.name for p in (tmp_path / "m").rglob("*"))
  _edit_model_json(tmp_path / "m", architecture="dilated", dilations=[1, 2])
  dilated = models.ModelConfig(width=4, depth=2, architecture="dilated", dilations=(1, 2))
  shapes = lambda c: jax.tree_util.tree_map(  # noqa: E731
      lambda x: x.shape, models.init_params(models.make_model(c), jax.random.key(0)))
  assert shapes(dilated) == shapes(cfg)  # what made the edit load silently before
  with pytest.raises(model_folder.CheckpointError) as info:
    checkpoint.read_model(tmp_path / "m")
  assert str(info.value) == (
      f"{tmp_path / 'm' / 'model.json'}: fields do not match the architecture params/ was saved "
      "with: model.architecture 'dilated' (saved: 'gdcnet'); model.dilations [1, 2] (saved: []) "
      "(model.json edited after saving? put the saved values back)")
  _edit_model_json(tmp_path / "m", architecture="gdcnet", dilations=[], residual_bound=0.25)
  with pytest.raises(model_folder.CheckpointError, match=r"model.residual_bound 0.25 \(saved: 0.5\)"):
    checkpoint.read_model(tmp_path / "m")
  assert sorted(p.name for p in (tmp_path / "m").rglob("*")) == before  # reading writes nothing


def test_checkpoints_saved_before_the_record_still_load(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  params = _save(tmp_path / "m", cfg)
  meta_path = tmp_path / "m" / "params" / "_CHECKPOINT_METADATA"
  meta = json.loads(meta_path.read_text())
  assert meta["custom_metadata"][checkpoint.SAVED_ARCHITECTURE_KEY] == cfg.to_dict() | {
      "dilations": [], "widths": [], "decoder_depths": []}
  meta["custom_metadata"] = {}  # as the first shipped checkpoints were written
  meta_path.write_text(json.dumps(meta))
  loaded, loaded_cfg, _ = checkpoint.read_model(tmp_path / "m")
  assert loaded_cfg == cfg
  jax.tree_util.tree_map(np.testing.assert_array_equal, loaded, params)
  from gdc_jax.restoration import registry  # pylint: disable=g-import-not-at-top

  for name in registry.SHIPPED_MODELS:
    assert checkpoint.read_model(registry.model_dir(name))[1].width == 32
