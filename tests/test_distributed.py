"""Multi-process training: two jax.distributed processes match one process with two devices.

Each process of the 2-process run has one CPU device and reads its half of
every global batch (data.train_batches' process split); the reference is one
process with two (fake) CPU devices, so both run the same program over a
2-device mesh and differ only in where the halves come from and in the
all-reduce (gloo between processes, in-process otherwise).
"""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from gdc_jax.restoration import checkpoint
from gdc_jax.files import formats
from gdc_jax.training import run_state
from gdc_jax.training import train
from gdc_jax.training import train_log

import tiny_dataset

pytestmark = pytest.mark.slow  # subprocess mains / processes: .ci/run runs them (-m slow)


REPO = Path(__file__).resolve().parents[1]
RUN = dict(schedule="constant", lr=1e-3, steps=4, eval_every=2)

_SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
import jax
if {process_id} is not None:
  jax.distributed.initialize(coordinator_address="127.0.0.1:{port}", num_processes=2,
                             process_id={process_id})
import tiny_dataset
from gdc_jax.training import train
assert len(jax.devices()) == 2, jax.devices()
config = tiny_dataset.micro_config({dataset!r}, **json.loads({run!r}))
results = train.train_and_evaluate(config, {workdir!r})
print("RESULT", json.dumps(results))
"""


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _start(dataset, workdir, process_id=None, port=0, devices=1):
  script = _SCRIPT.format(tests=str(REPO / "tests"), process_id=process_id, port=port,
                          dataset=str(dataset), run=json.dumps(RUN), workdir=str(workdir))
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  env.update(JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir or "",
             JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
             JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
  if devices > 1:
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
  return subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _results(proc) -> dict:
  stdout, stderr = proc.communicate(timeout=420)
  assert proc.returncode == 0, stderr[-3000:]
  return json.loads(stdout.split("RESULT", 1)[1])


def _state(workdir, config, which):
  state, progress = train.load_train_state(workdir, config, which)
  return jax.device_get(state), progress


def test_two_processes_match_one_process_with_two_devices(tmp_path):
  dataset = tiny_dataset.make_dataset(tmp_path / "dataset")
  port = _free_port()
  # All three at once: the two processes of the distributed run, and the reference.
  procs = [_start(dataset, tmp_path / "two", process_id=i, port=port) for i in range(2)]
  reference = _start(dataset, tmp_path / "one", devices=2)
  two = [_results(p) for p in procs]
  one = _results(reference)
  untimed = lambda r: {k: v for k, v in r["train"].items() if not k.endswith("per_second")}
  assert two[0]["final"] == two[1]["final"] and untimed(two[0]) == untimed(two[1])  # replicated
  assert two[0]["step"] == one["step"] == 4 and two[0]["best_step"] == one["best_step"]
  for key, value in one["final"].items():
    assert two[0]["final"][key] == pytest.approx(value, rel=1e-5, abs=1e-6), key

  config = tiny_dataset.micro_config(dataset, **RUN)
  # Tolerance: both sum the same two half-batch gradients; the order of the
  # all-reduce may differ in the last bit, and Adam can amplify a near-zero
  # gradient's difference to a fraction of lr = 1e-3 per step (test_train's
  # four-device note). A wrong split or a missed shard moves weights by O(lr).
  for which in (run_state.LATEST, run_state.BEST):
    (a, pa), (b, pb) = _state(tmp_path / "two", config, which), _state(tmp_path / "one", config, which)
    assert pa["step"] == pb["step"]
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params),
                    strict=True):
      np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)

  # Written once and correctly: one checkpoint per manager, one row per log, the export loads.
  workdir = tmp_path / "two"
  assert sorted(p.name for p in (workdir / "checkpoints" / "latest").iterdir()) == ["4"]
  assert len(list((workdir / "checkpoints" / "best").iterdir())) == 1
  rows = [(r["step"], r["split"]) for r in formats.read_jsonl(workdir / train_log.METRICS_JSONL)]
  assert rows == [(2, "train"), (2, "val"), (4, "train"), (4, "val")]
  assert not [p for p in workdir.rglob(".*") if p.name.endswith((".tmp", ".old"))]
  params, model_config, metadata = checkpoint.read_model(workdir)
  assert model_config == checkpoint.read_model(tmp_path / "one")[1]
  assert metadata["step"] == two[0]["best_step"]
  best, _ = _state(workdir, config, run_state.BEST)
  for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(best.params),
                  strict=True):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
