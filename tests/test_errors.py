"""gdc_jax.errors and the entry points: one line per known error, 130 on Ctrl-C, quiet logs."""

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gdc_jax import errors
from gdc_jax.files import atomic

REPO = Path(__file__).resolve().parents[1]


def _raise(error):
  def fn():
    raise error
  return fn


def test_a_known_error_is_one_line_and_exit_1(capsys):
  assert errors.handle(_raise(errors.ConfigError("config.batch = 0: need >= 1")), "prog") == 1
  assert capsys.readouterr().err == "prog: error: config.batch = 0: need >= 1\n"
  assert errors.handle(_raise(FileNotFoundError(2, "No such file or directory", "/x/y")),
                       "prog") == 1
  assert capsys.readouterr().err == "prog: error: /x/y: No such file or directory\n"
  assert errors.handle(_raise(atomic.FormatError("a.png:\n  truncated")), "prog") == 1
  assert capsys.readouterr().err == "prog: error: a.png: truncated\n"


def test_ctrl_c_exits_130_and_sigterm_143(capsys):
  assert errors.handle(_raise(KeyboardInterrupt()), "prog") == 130
  assert capsys.readouterr().err == "prog: interrupted\n"
  assert errors.handle(_raise(errors.Terminated()), "prog") == 143


def test_debug_adds_the_traceback_and_bugs_keep_theirs(capsys, monkeypatch):
  assert errors.handle(_raise(errors.ConfigError("bad")), "prog", debug=True) == 1
  assert "Traceback" in capsys.readouterr().err
  with pytest.raises(ZeroDivisionError):  # not a known kind: a bug, re-raised as is
    errors.handle(lambda: 1 / 0, "prog")
  monkeypatch.setenv(errors.DEBUG_ENV, "1")
  assert errors.debug_requested()
  monkeypatch.setenv(errors.DEBUG_ENV, "0")
  assert not errors.debug_requested() and errors.debug_requested(True)


def _orbax_record(level):
  return logging.LogRecord("absl", level, "/venv/lib/python3.11/site-packages/orbax/checkpoint/x.py",
                           1, "msg", (), None)


def test_third_party_info_is_dropped_unless_asked_for():
  absl_logger = logging.getLogger("absl")
  try:
    errors.quiet_third_party_logs()
    assert not absl_logger.filter(_orbax_record(logging.INFO))
    assert absl_logger.filter(_orbax_record(logging.WARNING))
    own = logging.LogRecord("absl", logging.INFO, str(REPO / "experiments/train.py"), 1, "m", (), None)
    assert absl_logger.filter(own)
    errors.quiet_third_party_logs(levels={"orbax": "INFO"})  # --logger_levels=orbax:INFO
    logging.getLogger("orbax").setLevel(logging.INFO)
    assert absl_logger.filter(_orbax_record(logging.INFO))
    errors.quiet_third_party_logs(verbose=True)  # --verbosity given
    assert logging.getLogger("jax").level == logging.NOTSET
  finally:
    absl_logger.removeFilter(errors._FILTER)  # pylint: disable=protected-access
    for package in errors.THIRD_PARTY:
      logging.getLogger(package).setLevel(logging.NOTSET)


def _run(args, cwd=REPO, timeout=120, **env):
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO), **env}
  return subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True,
                        text=True, timeout=timeout)


@pytest.mark.slow
def test_train_main_refuses_an_impossible_config_in_one_line(tmp_path):
  proc = _run(["experiments.train", f"--config={REPO}/experiments/configs/tiny.py",
               f"--workdir={tmp_path / 'w'}", "--config.warmup_steps=2000"])
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [
      "experiments.train: error: config.warmup_steps = 2000: need 0 <= warmup_steps <= steps "
      "= 1500"]
  assert not (tmp_path / "w").exists()  # nothing made, nothing written
  debug = _run(["experiments.train", f"--config={REPO}/experiments/configs/tiny.py",
                f"--workdir={tmp_path / 'w'}", "--config.batch=0", "--debug"])
  assert debug.returncode == 1 and "Traceback" in debug.stderr and "config.batch = 0" in debug.stderr


@pytest.mark.slow
def test_ablation_default_config_resolves_outside_the_repo(tmp_path):
  proc = _run(["experiments.ablate_losses", f"--workdir={tmp_path / 'w'}", "--config.steps=0"],
              cwd=tmp_path)
  assert proc.returncode == 1, proc.stderr[-2000:]
  assert "config.steps = 0" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_evaluate_refuses_to_tune_and_score_on_one_split(tmp_path):
  args = ["experiments.evaluate", f"--dataset_dir={tmp_path / 'ds'}", "--split=val",
          "--baselines=box", f"--out_dir={tmp_path / 'eval'}"]
  proc = _run(args)
  assert proc.returncode == 1
  assert "--allow_tuning_on_the_scored_split" in proc.stderr and "Traceback" not in proc.stderr
  assert not (tmp_path / "eval").exists()
  # Allowed explicitly, it goes on (and fails later, on the missing dataset, in one line).
  allowed = _run(args + ["--allow_tuning_on_the_scored_split"])
  assert allowed.returncode == 1 and "manifest" in allowed.stderr
  assert "Traceback" not in allowed.stderr
