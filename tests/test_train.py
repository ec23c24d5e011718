"""Training: steps lower the loss, compile once, resume exactly, shard, stop early, fail loudly."""

import functools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gdc_jax.restoration import checkpoint
from gdc_jax.restoration import model_folder
from gdc_jax.files import datasets
from gdc_jax.training import data
from gdc_jax import errors
from gdc_jax.core import models
from gdc_jax.training import train
from gdc_jax.training import train_log

import tiny_dataset

REPO = Path(__file__).resolve().parents[1]
# Constant learning rate: a run's schedule must not depend on where it stopped.
RUN = dict(schedule="constant", lr=1e-3, steps=8, eval_every=4)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
  return tiny_dataset.make_dataset(tmp_path_factory.mktemp("dataset"))


@pytest.fixture(scope="module")
def fixed_batch(dataset_dir):
  config = tiny_dataset.micro_config(dataset_dir)
  return next(data.train_batches(datasets.load_manifest(dataset_dir), config))


@pytest.fixture(scope="module")
def full_run(dataset_dir, tmp_path_factory):
  """An uninterrupted 8-step run (the reference for resume and sharding)."""
  workdir = tmp_path_factory.mktemp("full")
  config = tiny_dataset.micro_config(dataset_dir, **RUN)
  results = train.train_and_evaluate(config, str(workdir))
  return config, workdir, results


@pytest.fixture(scope="module")
def four_step_run(dataset_dir, tmp_path_factory):
  """The first half of full_run, stopped after its first validation (copy before use)."""
  workdir = tmp_path_factory.mktemp("four")
  config = tiny_dataset.micro_config(dataset_dir, **{**RUN, "steps": 4})
  results = train.train_and_evaluate(config, str(workdir))
  assert results["step"] == 4
  return workdir


def _params(workdir, config):
  state, _ = train.load_train_state(workdir, config)
  return jax.device_get(state.params)


def _assert_trees_close(a, b, **tol):
  for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), **tol)


@pytest.mark.parametrize("loss, bounded", [
    ("normal", True), ("height", False), ("laplacian", False), ("gradient", False)])
def test_one_step_lowers_the_loss(fixed_batch, loss, bounded):
  # Adam's first step moves every weight by about lr; keep it in the linear regime.
  config = tiny_dataset.micro_config("", loss=loss, bounded=bounded, schedule="constant", lr=1e-5)
  model = models.make_model(config)
  optimizer = train.make_optimizer(config)
  loss_fn = train.make_loss_fn(config.loss)
  state = train.init_train_state(config, model, optimizer, train.make_mesh())
  step = jax.jit(functools.partial(train.train_step, model=model, optimizer=optimizer,
                                   loss_fn=loss_fn,
                                   saturation_threshold=config.saturation_threshold))
  state, before = step(state, fixed_batch)
  _, after = step(state, fixed_batch)  # Metrics are of the params before each step.
  assert float(after["loss"]) < float(before["loss"])


def test_combined_loss_adds_the_weighted_height_term(fixed_batch):
  residual = jnp.full(fixed_batch["gray"].shape, 0.1)
  args = (residual, fixed_batch["gray"], fixed_batch["truth"], fixed_batch["mask"])
  combined = train.make_loss_fn("normal", 0.25)(*args)
  expected = train.losses.normal_loss(*args) + 0.25 * train.losses.height_loss(*args)
  np.testing.assert_allclose(combined, expected, rtol=1e-6)


def test_train_step_compiles_once(fixed_batch):
  config = tiny_dataset.micro_config("")
  model = models.make_model(config)
  optimizer = train.make_optimizer(config)
  mesh = train.make_mesh()
  traces = []

  def counted(state, batch, **kwargs):
    traces.append(1)
    return train.train_step(state, batch, **kwargs)

  step = jax.jit(functools.partial(counted, model=model, optimizer=optimizer,
                                   loss_fn=train.make_loss_fn(config.loss),
                                   saturation_threshold=config.saturation_threshold),
                 donate_argnums=0)
  library_step = train.jit_train_step(config, model, optimizer, mesh)
  state = train.init_train_state(config, model, optimizer, mesh)
  other = train.init_train_state(config, model, optimizer, mesh)
  for _ in range(3):
    state, _ = step(state, fixed_batch)
    other, _ = library_step(other, fixed_batch)
  assert len(traces) == 1
  assert library_step._cache_size() == 1  # pylint: disable=protected-access
  assert int(state.step) == 3


def test_run_writes_the_workdir_layout(full_run):
  config, workdir, results = full_run
  assert results["step"] == 8 and not results["stopped_early"]
  assert results["best_step"] in (4, 8)
  for key in ("loss", "psnr_db", "capped_mean_deg", "saturated_fraction", "residual_mean"):
    assert np.isfinite(results["final"][key])
  assert results["train"]["pixels_per_second"] > 0
  params, model_config, metadata = checkpoint.read_model(workdir)
  assert model_config == models.ModelConfig.from_config(config)
  assert metadata["step"] == results["best_step"]
  lines = [json.loads(l) for l in (workdir / "metrics.jsonl").read_text().splitlines()]
  assert [l["step"] for l in lines if l["split"] == "val"] == [4, 8]
  assert any(l["split"] == "train" and "saturated_fraction" in l for l in lines)
  assert list((workdir / "tensorboard").glob("events.out.tfevents.*"))
  assert json.loads((workdir / "results.json").read_text())["step"] == 8


def _metric_rows(workdir):
  return [json.loads(l) for l in (workdir / "metrics.jsonl").read_text().splitlines()]


def test_resumed_run_matches_an_uninterrupted_one(full_run, four_step_run, tmp_path, caplog):
  config, full_dir, _ = full_run
  shutil.copytree(four_step_run, tmp_path, dirs_exist_ok=True)
  # What a kill after the log of step 6 leaves: a row the resumed run writes again, half a row.
  with open(tmp_path / "metrics.jsonl", "a", encoding="utf-8") as f:
    f.write(json.dumps({"step": 6, "split": "train", "loss": 123.0}) + "\n" + '{"step": 7, "spl')
  (tmp_path / ".config.abcd1234.tmp.json").write_text("{")  # a killed write's temporary
  with caplog.at_level("WARNING"):
    resumed = train.train_and_evaluate(config, str(tmp_path))
  assert resumed["step"] == 8
  assert "changed schedule (steps 4 → 8)" in caplog.text  # four_step_run had steps = 4
  rows = _metric_rows(tmp_path)
  assert [(r["step"], r["split"]) for r in rows] == [
      (r["step"], r["split"]) for r in _metric_rows(full_dir)]
  assert all(r["loss"] != 123.0 for r in rows)
  assert not (tmp_path / ".config.abcd1234.tmp.json").exists()
  _assert_trees_close(_params(tmp_path, config), _params(full_dir, config), rtol=1e-6, atol=1e-7)
  state, _ = train.load_train_state(tmp_path, config)
  reference, _ = train.load_train_state(full_dir, config)
  _assert_trees_close(state.opt_state, reference.opt_state, rtol=1e-6, atol=1e-7)
  np.testing.assert_array_equal(jax.random.key_data(state.rng),
                                jax.random.key_data(reference.rng))


_SHARDED_SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
import jax
assert jax.device_count() == 4, jax.devices()
import tiny_dataset
from gdc_jax.training import train
config = tiny_dataset.micro_config({dataset!r}, **json.loads({run!r}))
results = train.train_and_evaluate(config, {workdir!r})
print("RESULT", json.dumps(results["final"]))
"""


@pytest.mark.slow
def test_training_on_four_devices_matches_one(full_run, tmp_path):
  config, full_dir, full_results = full_run
  script = _SHARDED_SCRIPT.format(tests=str(REPO / "tests"), dataset=config.dataset_dir,
                                  run=json.dumps(RUN), workdir=str(tmp_path))
  env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
         "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir or "",
         "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
         "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
  proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env, capture_output=True,
                        text=True, timeout=300)
  assert proc.returncode == 0, proc.stderr[-3000:]
  final = json.loads(proc.stdout.split("RESULT", 1)[1])
  assert final["psnr_db"] == pytest.approx(full_results["final"]["psnr_db"], abs=1e-3)
  # Adam moves each weight by about lr per step whatever the gradient's size, so
  # a weight whose gradient is near zero (the output bias) can differ by a
  # fraction of lr = 1e-3 when 4 devices sum the batch in another order. A
  # sharding bug (a wrong mean, a missed shard) moves weights by O(lr · steps).
  _assert_trees_close(_params(tmp_path, config), _params(full_dir, config), rtol=1e-4, atol=1e-4)


def test_early_stopping_fires_on_a_plateau(dataset_dir, tmp_path):
  # A tiny lr and min_delta 10 dB: val PSNR never improves after the first evaluation.
  config = tiny_dataset.micro_config(dataset_dir, schedule="constant", lr=1e-9, steps=40,
                                     eval_every=2, patience=2, min_delta=10.0)
  results = train.train_and_evaluate(config, str(tmp_path))
  assert results["stopped_early"]
  assert results["step"] == 6 and results["best_step"] == 2
  again = train.train_and_evaluate(config, str(tmp_path))  # A finished run stays finished.
  assert again["step"] == 6 and again["stopped_early"]


def test_nan_batch_stops_and_keeps_the_last_good_checkpoint(full_run, four_step_run, tmp_path,
                                                            monkeypatch):
  config, _, _ = full_run
  shutil.copytree(four_step_run, tmp_path, dirs_exist_ok=True)
  good = _params(tmp_path, config)

  real_batches = data.train_batches

  def poisoned(*args, **kwargs):
    for i, batch in enumerate(real_batches(*args, **kwargs)):
      if i == 1:
        batch = {**batch, "truth": np.full_like(batch["truth"], np.nan)}
      yield batch

  monkeypatch.setattr(train.data, "train_batches", poisoned)
  with pytest.raises(train_log.NonFiniteError, match="non-finite loss") as info:
    train.train_and_evaluate(config, str(tmp_path))
  assert info.value.step == 6 and info.value.last_good_step == 4
  state, progress = train.load_train_state(tmp_path, config)
  assert progress["step"] == 4 and int(state.step) == 4
  _assert_trees_close(jax.device_get(state.params), good, rtol=0, atol=0)
  assert checkpoint.read_model(tmp_path)[2]["step"] == 4


@pytest.mark.slow
def test_the_train_main_makes_its_dataset_then_trains(tmp_path):
  # experiments.train: data_gen makes <workdir>/dataset (dataset_dir empty), the library trains.
  overrides = dict(generate_scenes=5, generate_views=1, generate_resolution=32, width=4, depth=1,
                   patch=16, batch=2, steps=2, warmup_steps=1, eval_every=2, log_every=1,
                   eval_crop=16, eval_max_images=1, eval_batch=1, data_threads=1,
                   progress_bar=False)
  cmd = [sys.executable, "-m", "experiments.train", "--config=experiments/configs/tiny.py",
         f"--workdir={tmp_path}", *(f"--config.{k}={v}" for k, v in overrides.items())]
  env = {**os.environ, "JAX_PLATFORMS": "cpu"}
  proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
  assert proc.returncode == 0, proc.stderr[-3000:]
  assert (tmp_path / "dataset" / "manifest.json").is_file()
  recorded = json.loads((tmp_path / "config.json").read_text())
  assert recorded["dataset_dir"] == str(tmp_path / "dataset")
  assert json.loads((tmp_path / "results.json").read_text())["step"] == 2


def test_an_empty_dataset_dir_is_a_clear_error(tmp_path):
  config = tiny_dataset.micro_config("")
  with pytest.raises(datasets.DatasetError, match="config.dataset_dir is empty"):
    train.train_and_evaluate(config, str(tmp_path))


def test_resume_with_a_changed_width_fails_before_config_json_changes(four_step_run, tmp_path):
  shutil.copytree(four_step_run, tmp_path, dirs_exist_ok=True)
  before = (tmp_path / "config.json").read_bytes()
  config = tiny_dataset.micro_config(json.loads(before)["dataset_dir"],
                                     **{**RUN, "steps": 4, "width": 16})
  with pytest.raises(errors.ConfigError, match=r"width 8 → 16.*new --workdir"):
    train.train_and_evaluate(config, str(tmp_path))
  assert (tmp_path / "config.json").read_bytes() == before
  other_data = tiny_dataset.micro_config(str(tmp_path / "elsewhere"), **{**RUN, "steps": 4})
  with pytest.raises(errors.ConfigError, match="dataset_dir"):
    train.train_and_evaluate(other_data, str(tmp_path))
  assert (tmp_path / "config.json").read_bytes() == before


@pytest.mark.parametrize("field, value, message", [
    ("batch", 0, "config.batch = 0"), ("patch", 0, "config.patch = 0"),
    ("steps", 0, "config.steps = 0"), ("warmup_steps", 9, "warmup_steps <= steps = 8"),
    ("lr", float("nan"), "config.lr = nan"), ("lr", -1e-3, "config.lr = -0.001"),
    ("loss", "normal+0.1*lapl", "unknown loss 'lapl'"),
    ("early_stopping_metric", "psnr", "early_stopping_metric")])
def test_impossible_configs_fail_before_the_workdir_is_made(dataset_dir, tmp_path, field, value,
                                                            message):
  config = tiny_dataset.micro_config(dataset_dir, **{**RUN, "schedule": "cosine"})
  setattr(config, field, value)
  with pytest.raises(errors.ConfigError, match=message):
    train.train_and_evaluate(config, str(tmp_path / "w"))
  assert not (tmp_path / "w").exists()


def test_a_corrupt_latest_checkpoint_falls_back_to_an_older_one(full_run, tmp_path, caplog):
  config, full_dir, full_results = full_run
  shutil.copytree(full_dir, tmp_path, dirs_exist_ok=True)
  latest = tmp_path / "checkpoints" / "latest" / "8"
  for data_file in (latest / "state" / "d").iterdir():
    data_file.write_bytes(b"")  # truncated
  with caplog.at_level("WARNING"):
    results = train.train_and_evaluate(config, str(tmp_path))
  assert f"{latest}: checkpoint unreadable" in caplog.text
  assert (latest.parent / "8.unreadable").is_dir()
  assert results["step"] == 8
  assert results["final"]["psnr_db"] == pytest.approx(full_results["final"]["psnr_db"], abs=1e-4)
  steps = [(r["step"], r["split"]) for r in _metric_rows(tmp_path)]
  assert len(steps) == len(set(steps))


def test_trim_metrics_log_keeps_rows_up_to_the_step(tmp_path):
  path = tmp_path / "metrics.jsonl"
  path.write_text("".join(json.dumps({"step": s, "split": "train"}) + "\n" for s in (2, 4, 6))
                  + "garbage\n")
  assert train_log.trim_metrics_log(path, 4) == 2
  assert [json.loads(l)["step"] for l in path.read_text().splitlines()] == [2, 4]
  assert train_log.trim_metrics_log(path, 4) == 0


def _train_main(dataset_dir, workdir, **overrides) -> list[str]:
  """The command of experiments.train with a micro model on `dataset_dir`."""
  overrides = dict(dict(dataset_dir=dataset_dir, width=4, depth=1, patch=16, batch=2,
                        warmup_steps=1, eval_crop=16, eval_max_images=1, eval_batch=1,
                        data_threads=1), **overrides)
  return [sys.executable, "-m", "experiments.train", "--config=experiments/configs/tiny.py",
          f"--workdir={workdir}", *(f"--config.{k}={v}" for k, v in overrides.items())]


CPU_ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


@pytest.mark.slow
def test_a_30_step_run_of_the_train_main_prints_under_30_lines(dataset_dir, tmp_path):
  cmd = _train_main(dataset_dir, tmp_path, steps=30, eval_every=10, log_every=5)
  proc = subprocess.run(cmd, cwd=REPO, env=CPU_ENV, capture_output=True, text=True, timeout=300)
  assert proc.returncode == 0, proc.stderr[-3000:]
  lines = (proc.stdout + proc.stderr).count("\n")  # a tqdm bar redraws with \r: one line
  assert lines < 30, proc.stdout + proc.stderr
  assert "orbax" not in proc.stderr and "step_s" not in proc.stderr
  assert proc.stderr.count("step 10: val loss") == 1


@pytest.mark.slow
def test_ctrl_c_stops_the_train_main_with_130_and_no_traceback(dataset_dir, tmp_path):
  import signal  # pylint: disable=g-import-not-at-top
  import time  # pylint: disable=g-import-not-at-top

  # patience: no early stop can end the run before the signal comes (a loaded machine).
  cmd = _train_main(dataset_dir, tmp_path / "w", steps=100_000, eval_every=50, log_every=10,
                    patience=100_000)
  log = tmp_path / "stderr.txt"
  with open(log, "w") as stderr:
    proc = subprocess.Popen(cmd, cwd=REPO, env=CPU_ENV, stdout=subprocess.DEVNULL, stderr=stderr)
    deadline = time.time() + 120
    while "step 50: val" not in log.read_text() and time.time() < deadline:
      time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
  text = log.read_text()
  assert proc.returncode == 130, text[-3000:]
  assert "Traceback" not in text and text.rstrip().endswith("experiments.train: interrupted")
  assert (tmp_path / "w" / "config.json").is_file()


def test_checkpoints_of_another_width_are_refused_and_kept(four_step_run, tmp_path):
  # Without config.json to compare with, the restore itself finds the mismatch.
  shutil.copytree(four_step_run, tmp_path, dirs_exist_ok=True)
  dataset = json.loads((tmp_path / "config.json").read_text())["dataset_dir"]
  (tmp_path / "config.json").unlink()
  config = tiny_dataset.micro_config(dataset, **{**RUN, "steps": 4, "width": 16})
  with pytest.raises(model_folder.CheckpointError, match="none of the checkpoints restores"):
    train.train_and_evaluate(config, str(tmp_path))
  assert not list((tmp_path / "checkpoints").glob("*/*.unreadable"))  # nothing set aside
  assert not (tmp_path / "config.json").exists()


def test_init_from_starts_from_a_model_and_refuses_another_architecture(full_run, dataset_dir,
                                                                       tmp_path):
  config, workdir, _ = full_run
  source = model_folder.resolve_model_dir(workdir)
  want, _, _ = checkpoint.read_model(source)
  tuned = tiny_dataset.micro_config(dataset_dir, **{**RUN, "steps": 4, "lr": 1e-9,
                                                    "init_from": str(source)})
  train.train_and_evaluate(tuned, str(tmp_path / "tuned"))
  got = _params(tmp_path / "tuned", tuned)
  for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
    np.testing.assert_allclose(a, b, atol=1e-6)  # lr 1e-9: still the source's params
  wider = tiny_dataset.micro_config(dataset_dir, **{**RUN, "width": 12, "init_from": str(source)})
  with pytest.raises(model_folder.CheckpointError):
    train.train_and_evaluate(wider, str(tmp_path / "wider"))


def test_init_grow_starts_a_deeper_network_as_the_source(full_run, dataset_dir, tmp_path):
  _, workdir, _ = full_run
  source = model_folder.resolve_model_dir(workdir)
  want, small, _ = checkpoint.read_model(source)
  grow = dict(RUN, steps=4, lr=1e-9, init_from=str(source), init_grow=True)
  deeper = tiny_dataset.micro_config(dataset_dir, **{**grow, "depth": small.depth + 1})
  train.train_and_evaluate(deeper, str(tmp_path / "deeper"))
  got = _params(tmp_path / "deeper", deeper)
  for name in want:
    for a, b in zip(jax.tree_util.tree_leaves(got[name]), jax.tree_util.tree_leaves(want[name])):
      np.testing.assert_allclose(a, b, atol=1e-6)
  new = got[f"block{small.depth}"]
  assert np.abs(new["conv1"]["kernel"]).max() < 1e-6 and np.abs(new["conv0"]["kernel"]).max() > 0
  gray = np.random.default_rng(0).uniform(0, 255, (1, 24, 24, 1)).astype(np.float32)
  np.testing.assert_allclose(models.make_model(models.ModelConfig.from_config(deeper)).apply(
      {"params": got}, gray), models.make_model(small).apply({"params": want}, gray), atol=1e-5)
  for field, value in (("depth", small.depth - 1), ("width", small.width + 4)):
    other = tiny_dataset.micro_config(dataset_dir, **{**grow, field: value})
    with pytest.raises(model_folder.CheckpointError, match="but for fewer blocks"):
      train.train_and_evaluate(other, str(tmp_path / field))


# ----------------------------------------------------------------------------
# A dataset the run cannot train on is refused before the workdir changes (issue 25, §8).


def _listing(folder: Path) -> list[str] | None:
  """Every path under `folder` (None if it does not exist): the workdir before and after."""
  return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else None


def test_a_patch_larger_than_the_images_fails_before_the_workdir_changes(dataset_dir, tmp_path):
  config = tiny_dataset.micro_config(dataset_dir, **RUN)
  config.patch = 100_000
  message = r"config.patch = 100000: larger than the images of .*manifest.json \(resolution 64\)"
  with pytest.raises(errors.ConfigError, match=message):
    train.train_and_evaluate(config, str(tmp_path / "w"))
  assert _listing(tmp_path / "w") is None
  kept = tmp_path / "kept"
  kept.mkdir()
  (kept / "notes.txt").write_text("mine")
  with pytest.raises(errors.ConfigError, match=message):
    train.train_and_evaluate(config, str(kept))
  assert _listing(kept) == ["notes.txt"]  # no config.json, checkpoints/, tensorboard/, lock


def test_a_smaller_training_image_is_named_before_the_workdir_is_made(dataset_dir, tmp_path):
  dataset = Path(shutil.copytree(dataset_dir, tmp_path / "dataset"))
  from gdc_jax.files import formats  # pylint: disable=g-import-not-at-top

  formats.write_png(dataset / "samples/s00002_v00/mask.png", np.zeros((40, 40), np.uint8))
  config = tiny_dataset.micro_config(dataset, **{**RUN, "patch": 48})
  with pytest.raises(errors.ConfigError, match=r"config.patch = 48: larger than the training "
                                               r"sample s00002_v00 \(40x40, .*mask.png\)"):
    train.train_and_evaluate(config, str(tmp_path / "w"))
  assert _listing(tmp_path / "w") is None


@pytest.mark.parametrize("sample, keep_bytes, message", [
    ("s00000_v00", None, "not a readable OpenEXR file"),  # the first training image: decoded
    ("s00003_v00", 100, "not a readable EXR file"),  # another: its header is read (cut in it)
    ("s00004_v00", None, "not a readable OpenEXR file")])  # a validation image: decoded
def test_a_truncated_exr_fails_before_the_workdir_is_made(dataset_dir, tmp_path, sample,
                                                          keep_bytes, message):
  dataset = Path(shutil.copytree(dataset_dir, tmp_path / "dataset"))
  height = dataset / "samples" / sample / "height.exr"
  whole = height.read_bytes()
  height.write_bytes(whole[:keep_bytes or len(whole) // 2])  # None: the first half
  config = tiny_dataset.micro_config(dataset, **RUN)
  with pytest.raises(errors.UserError, match=f"{sample}/height.exr: {message}"):
    train.train_and_evaluate(config, str(tmp_path / "w"))
  assert _listing(tmp_path / "w") is None


@pytest.mark.slow
def test_the_train_main_refuses_a_patch_larger_than_the_images_in_one_line(dataset_dir, tmp_path):
  proc = subprocess.run(_train_main(dataset_dir, tmp_path / "w", patch=100_000), cwd=REPO,
                        env=CPU_ENV, capture_output=True, text=True, timeout=300)
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [
      f"experiments.train: error: config.patch = 100000: larger than the images of "
      f"{dataset_dir / 'manifest.json'} (resolution 64)"]
  assert _listing(tmp_path) == []


def test_the_loss_warmup_trains_with_its_loss_and_the_model_says_which(dataset_dir, tmp_path):
  run = {**RUN, "steps": 4}
  warm = tiny_dataset.micro_config(dataset_dir, **run, loss="normal", warmup_loss="gradient",
                                   warmup_loss_steps=4)
  plain = tiny_dataset.micro_config(dataset_dir, **run, loss="gradient")
  train.train_and_evaluate(warm, str(tmp_path / "warm"))
  train.train_and_evaluate(plain, str(tmp_path / "plain"))
  # Every step of the run was a warm-up step: the same parameters as a gradient-loss run.
  _assert_trees_close(_params(tmp_path / "warm", warm), _params(tmp_path / "plain", plain),
                      rtol=1e-5, atol=1e-6)
  meta = json.loads((tmp_path / "warm" / model_folder.BEST_MODEL_DIR / "model.json").read_text())
  assert meta["metadata"]["step"] == 4 and meta["metadata"]["loss"] == "gradient"
  # Past the warm-up, the model was trained with config.loss too.
  after = tiny_dataset.micro_config(dataset_dir, **run, loss="normal", warmup_loss="gradient",
                                    warmup_loss_steps=2)
  train.train_and_evaluate(after, str(tmp_path / "after"))
  meta = json.loads((tmp_path / "after" / model_folder.BEST_MODEL_DIR / "model.json").read_text())
  assert meta["metadata"]["loss"] == "normal"
