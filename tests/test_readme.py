"""The README's commands run as written: every `gdc` and `python -m` line of its code blocks parses.

The fenced code blocks are read as a shell would (line continuations,
comments, `&&`, quoted `--wrap '...'` commands inside them). Each `gdc ...`
line is parsed by the gdc parser itself (nothing runs); each `python -m
MODULE ...` line by the module's own flags, in a fresh interpreter (absl
mains: their flags and --config overrides parsed, then exit before main;
other mains: `--help`). The convention is checked too: the install block
activates the virtualenv, and no later block names `.venv/bin/` or the
system `python3`.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import shlex
import subprocess
import sys
import tomllib
from concurrent import futures
from pathlib import Path

import pytest

from gdc_jax.apps import cli
from gdc_jax.apps import main

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")
# Modules of the standard library or of tools that the README runs but this test does not parse.
NOT_PARSED = {"venv", "pytest"}
SHELL_BLOCKS = ("", "sh", "bash", "shell", "console")


def code_blocks(text: str) -> list[tuple[str, str]]:
  """(language, body) of every fenced code block."""
  return re.findall(r"^```(\w*)\n(.*?)^```", text, re.MULTILINE | re.DOTALL)


def shell_commands(body: str) -> list[list[str]]:
  """The simple commands of a shell block, as argv lists (comments, continuations and
  `&&` / `;` / `|` / `$(...)` handled; a quoted argument with a command inside, such as
  sbatch's --wrap '...', gives that command too)."""
  text = body.replace("\\\n", " ")
  commands = []
  for line in text.splitlines():
    lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|()")
    lexer.whitespace_split = True
    lexer.commenters = "#"
    current = []
    for token in lexer:
      if token and set(token) <= set(";&|()"):
        commands.append(current)
        current = []
        continue
      current.append(token)
      if " " in token:  # a quoted command line: sbatch --wrap 'python -m ...'
        commands.extend(shell_commands(token))
    commands.append(current)
  return [[re.sub(r"\$\w+", "0", arg) for arg in c] for c in commands if c]


def readme_commands() -> list[list[str]]:
  return [c for lang, body in code_blocks(README) if lang in SHELL_BLOCKS
          for c in shell_commands(body)]


def gdc_commands() -> list[list[str]]:
  return [c[1:] for c in readme_commands() if c[0] == "gdc"]


def module_commands() -> list[list[str]]:
  """[MODULE, args...] of each `python -m MODULE args` (also python3, after `nice -n N`)."""
  found = []
  for c in readme_commands():
    if c[:2] == ["nice", "-n"]:
      c = c[3:]
    if len(c) > 2 and Path(c[0]).name in ("python", "python3") and c[1] == "-m":
      found.append(c[2:])
  return found


def test_the_readme_has_the_commands_this_test_reads():
  gdc = {c[0] for c in gdc_commands()}
  assert {"restore", "mesh", "displace", "shade", "app"} <= gdc
  modules = {c[0] for c in module_commands()}
  assert {"experiments.ablate_losses", "pytest", "experiments.train", "data_gen.make_dataset",
          "gdc_jax.apps.app"} <= modules
  assert ["data_gen.make_dataset", "--merge", "/shared/paper"] in module_commands()  # in --wrap


def test_one_convention_activate_once_after_the_install():
  blocks = [body for lang, body in code_blocks(README) if lang in SHELL_BLOCKS]
  install = blocks[0]
  assert "python3 -m venv .venv" in install and "source .venv/bin/activate" in install
  for body in blocks[1:]:
    assert ".venv/bin/" not in body and "python3 " not in body, body


@pytest.mark.parametrize("argv", gdc_commands(), ids=" ".join)
def test_each_gdc_line_parses(argv):
  args = cli.build_parser(main.COMMANDS).parse_args(argv)
  assert args.command == argv[0]


def test_each_pip_install_names_extras_that_exist():
  extras = set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
               ["optional-dependencies"])
  named = [extra for c in readme_commands() if c[:2] == ["pip", "install"] or
           c[1:3] == ["pip", "install"] for arg in c if arg.startswith(".[")
           for extra in arg[2:-1].split(",")]
  assert named and set(named) <= extras, set(named) - extras


def test_the_python_block_is_valid_python():
  for lang, body in code_blocks(README):
    if lang == "python":
      ast.parse(body)


# One fresh interpreter per line (absl's flags, and the --config.FIELD overrides that
# ml_collections defines while parsing, are global): set argv, import the module, parse the
# line with its flags (absl mains), or run it with --help (the others).
_DRIVER = r"""
import importlib, json, runpy, sys
module, args = sys.argv[1], json.loads(sys.argv[2])
sys.argv = [module] + args  # ml_collections applies a default config's overrides on import
from absl import flags
before = set(flags.FLAGS)
importlib.import_module(module)
if set(flags.FLAGS) - before:  # an absl main: its flags and --config overrides, then stop
  flags.FLAGS(sys.argv)
else:
  sys.argv = [module, "--help"]
  try:
    runpy.run_module(module, run_name="__main__")
  except SystemExit as e:
    assert not e.code, e.code
print("PARSED")
"""


def _parse_module_line(argv: list[str]) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "-c", _DRIVER, argv[0], json.dumps(argv[1:])], cwd=REPO,
                        capture_output=True, text=True, timeout=240)


def test_each_python_m_line_parses():
  lines = [c for c in module_commands() if c[0] not in NOT_PARSED]
  lines = list({json.dumps(c): c for c in lines}.values())  # each line once
  with futures.ThreadPoolExecutor(4) as pool:  # a few interpreters at a time: jax imports
    results = list(pool.map(_parse_module_line, lines))
  failed = [f"python -m {' '.join(argv)}: {proc.stderr.strip().splitlines()[-1:]}"
            for argv, proc in zip(lines, results)
            if proc.returncode != 0 or "PARSED" not in proc.stdout]
  assert not failed, "\n".join(failed)


def test_modules_the_readme_runs_but_does_not_parse_exist():
  import importlib.util  # pylint: disable=g-import-not-at-top
  for name in {c[0] for c in module_commands()} & NOT_PARSED:
    assert importlib.util.find_spec(name) is not None, name


def test_inline_gdc_and_python_m_commands_name_what_exists():
  """The commands quoted in the text (`gdc mesh x.npy ...`, `python -m experiments.evaluate`)."""
  import importlib.util  # pylint: disable=g-import-not-at-top
  parser = cli.build_parser(main.COMMANDS, only="")
  subcommands = next(a for a in parser._actions  # pylint: disable=protected-access
                     if isinstance(a, argparse._SubParsersAction)).choices  # pylint: disable=protected-access
  spans = re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", README,
                                             flags=re.MULTILINE | re.DOTALL))
  for span in spans:
    for name in re.findall(r"^gdc ([a-z][\w-]*)", span):
      assert name in subcommands, f"`{span}`"
    for name in re.findall(r"\bpython3? -m ([\w.]+)", span):
      assert importlib.util.find_spec(name) is not None, f"`{span}`"
