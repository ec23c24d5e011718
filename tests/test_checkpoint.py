"""Model directories: round trip, workdir lookup, architecture mismatch."""

import json

import jax
import numpy as np
import pytest

from gdc_jax import checkpoint, models


def _save(path, cfg, seed=0):
  params = models.init_params(models.make_model(cfg), jax.random.key(seed))
  checkpoint.save_model(path, params, cfg, {"loss": "normal"})
  return params


def test_round_trip_and_overwrite(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / "m", cfg, seed=0)
  params = _save(tmp_path / "m", cfg, seed=1)  # overwrite in place
  loaded, loaded_cfg, meta = checkpoint.load_model(tmp_path / "m")
  assert loaded_cfg == cfg and meta == {"loss": "normal"}
  for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(loaded)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_workdir_with_best_model(tmp_path):
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / checkpoint.BEST_MODEL_DIR, cfg)
  _, loaded_cfg, _ = checkpoint.load_model(tmp_path)
  assert loaded_cfg == cfg


def test_missing_and_mismatched(tmp_path):
  with pytest.raises(checkpoint.CheckpointError, match="not a gdc_jax model directory"):
    checkpoint.load_model(tmp_path)
  cfg = models.ModelConfig(width=4, depth=1)
  _save(tmp_path / "m", cfg)
  with pytest.raises(checkpoint.CheckpointError, match="differs from the expected"):
    checkpoint.load_model(tmp_path / "m", expect=models.ModelConfig(width=8, depth=1))
  record = json.loads((tmp_path / "m" / "model.json").read_text())
  record["model"]["width"] = 8
  (tmp_path / "m" / "model.json").write_text(json.dumps(record))
  with pytest.raises(checkpoint.CheckpointError, match="do not fit|do not match"):
    checkpoint.load_model(tmp_path / "m")
