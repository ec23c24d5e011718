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


# ----------------------------------------------------------------------------
# A bad flag or config field is one line before main (errors.parse_flags), and the
# mains check their flag values and configs before anything is made (issue 25, §8).


CONFIG_FILE = """
import ml_collections

def get_config():
  return ml_collections.ConfigDict({"batch": 8, "lr": 0.1})
"""


def _flag_values(tmp_path, args, default_config=False):
  """(FlagValues, argv): --config (a file of {batch, lr}, as the mains') and --bits in 1..16."""
  from absl import flags  # pylint: disable=g-import-not-at-top
  from ml_collections import config_flags  # pylint: disable=g-import-not-at-top

  config_file = tmp_path / "config.py"
  config_file.write_text(CONFIG_FILE)
  argv = ["prog", *([] if default_config else [f"--config={config_file}"]), *args]
  flag_values = flags.FlagValues()
  config_flags.DEFINE_config_file("config", str(config_file) if default_config else None,
                                  flag_values=flag_values, sys_argv=argv)
  flags.DEFINE_integer("bits", 8, "bits", lower_bound=1, upper_bound=16, flag_values=flag_values)
  return flag_values, argv


@pytest.mark.parametrize("arg, line", [
    ("--config.nosuchfield=1", "--config.nosuchfield: the config has no field 'nosuchfield'"),
    ("--config.bach=4", "--config.bach: the config has no field 'bach'; did you mean "
                        "--config.batch?"),
    ("--config.model.width=4", "--config.model.width: the config has no field 'model'"),
    ("--config.batch.x=4", "--config.batch.x: the config has no field 'batch.x'"),
    ("--config.batch=abc", "flag --config.batch=abc: invalid literal for int() with base 10: "
                           "'abc'"),
    ("--bits=0", "flag --bits=0: 0 is not an integer in the range [1, 16]"),
    ("--nosuch=1", "Unknown command line flag 'nosuch'")])
def test_a_bad_flag_or_config_field_is_one_line_and_exit_1(tmp_path, capsys, arg, line):
  flag_values, argv = _flag_values(tmp_path, [arg])
  with pytest.raises(SystemExit) as exited:
    errors.parse_flags(argv, "prog", flag_values)
  assert exited.value.code == 1
  assert capsys.readouterr().err.splitlines() == [f"prog: error: {line}"]


def test_an_override_of_a_default_config_is_applied_on_import_and_caught_there(tmp_path, capsys):
  # A DEFINE_config_file with a default file (experiments.ablate_losses) applies the overrides
  # as it is defined: the main wraps its definition in errors.flag_errors.
  with pytest.raises(SystemExit) as exited, errors.flag_errors("prog", ["prog", "--config.bach=4"]):
    _flag_values(tmp_path, ["--config.bach=4"], default_config=True)
  assert exited.value.code == 1
  assert capsys.readouterr().err.splitlines() == [
      "prog: error: --config.bach: the config has no field 'bach'; did you mean --config.batch?"]


def test_good_flags_parse_and_debug_adds_the_traceback(tmp_path, capsys):
  flag_values, argv = _flag_values(tmp_path, ["--config.batch=4", "--bits=10", "rest"])
  assert errors.parse_flags(argv, "prog", flag_values) == ["prog", "rest"]
  assert flag_values.config.batch == 4 and flag_values.bits == 10
  flag_values, argv = _flag_values(tmp_path, ["--config.nosuch=1", "--debug"])
  with pytest.raises(SystemExit):
    errors.parse_flags(argv, "prog", flag_values)
  err = capsys.readouterr().err
  assert "Traceback" in err and err.splitlines()[-1] == (
      "prog: error: --config.nosuch: the config has no field 'nosuch'")


def test_an_attribute_error_outside_the_config_overrides_is_a_bug_and_keeps_its_traceback(
    tmp_path):
  from absl import flags  # pylint: disable=g-import-not-at-top

  flag_values, argv = _flag_values(tmp_path, ["--bits=3"])
  flags.register_validator("bits", lambda bits: bits.no_such_attribute, flag_values=flag_values)
  with pytest.raises(AttributeError):
    errors.parse_flags(argv, "prog", flag_values)


@pytest.mark.parametrize("field, value, message", [
    ("losses", ("height", "foo"), r"config.losses = \('height', 'foo'\): unknown loss 'foo'; "
                                  r"choose one of \['gradient', 'height', 'laplacian', 'normal'\]"),
    ("losses", ("normal", "normal"), "each once"),
    ("ablation.baselines", ("box", "nosuch"), "unknown baseline 'nosuch'; known: 8bit"),
    ("ablation.tune_metric", "psnrr", "config.ablation.tune_metric = 'psnrr': use one of psnr"),
    ("ablation.test_split", "tests", "config.ablation.test_split = 'tests'"),
    ("ablation.closeups", -1, "config.ablation.closeups = -1: need a whole number >= 0"),
    ("ablation.closeup_px", 0, "config.ablation.closeup_px = 0: need a whole number >= 1"),
    ("ablation.ood_dir", "/no/such/folder", "config.ablation.ood_dir = '/no/such/folder': not a "
                                            "folder"),
    ("patch", 0, "config.patch = 0")])
def test_the_ablation_config_is_checked_before_a_dataset_is_made(tmp_path, field, value, message):
  from experiments import ablate_losses  # pylint: disable=g-import-not-at-top
  from experiments.configs import ablation_micro  # pylint: disable=g-import-not-at-top

  config = ablation_micro.get_config()  # dataset_dir '': it would be made in the workdir
  holder, name = (config.ablation, field.split(".")[1]) if "." in field else (config, field)
  setattr(holder, name, value)
  with pytest.raises(errors.ConfigError, match=message):
    ablate_losses.run(config, tmp_path / "w")
  assert not (tmp_path / "w").exists()  # no dataset, no run, no tuning: nothing made


def test_tune_refine_checks_its_lists_as_they_are_parsed():
  from absl import flags  # pylint: disable=g-import-not-at-top
  from experiments import tune_refine  # pylint: disable=g-import-not-at-top

  assert tune_refine.parse_bits(["2", "8"]) == [2, 8]
  assert tune_refine.parse_grid(["10", "0.3"]) == [10.0, 0.3]
  for bad in (["0"], ["17"], ["x"], ["2.5"], []):
    with pytest.raises(flags.ValidationError, match="whole numbers in 1..16"):
      tune_refine.parse_bits(bad)
  for bad in (["abc"], ["0"], ["-1"], ["inf"], ["nan"]):
    with pytest.raises(flags.ValidationError, match="finite weights > 0"):
      tune_refine.parse_grid(bad)


@pytest.mark.slow
def test_train_main_refuses_an_unknown_config_field_in_one_line(tmp_path):
  proc = _run(["experiments.train", f"--config={REPO}/experiments/configs/tiny.py",
               f"--workdir={tmp_path / 'w'}", "--config.nosuchfield=1"])
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [
      "experiments.train: error: --config.nosuchfield: the config has no field 'nosuchfield'"]
  assert list(tmp_path.iterdir()) == []  # no workdir, no dataset, no temporary


@pytest.mark.slow
def test_tune_refine_main_refuses_bad_lists_in_one_line(tmp_path):
  proc = _run(["experiments.tune_refine", f"--checkpoint={tmp_path / 'm'}",
               f"--dataset_dir={tmp_path / 'ds'}", f"--out={tmp_path / 'out'}", "--grid=1,abc"])
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [
      "experiments.tune_refine: error: flag --grid=['1', 'abc']: need finite weights > 0"]
  assert list(tmp_path.iterdir()) == []
