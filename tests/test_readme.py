"""The commands of the README and the docs run as written: every `gdc` and `python -m` line parses.

The pages read are the README and every Markdown page of docs/ (docs/*.md,
docs/usage/*.md, and the guides' fenced shell blocks: their code cells are
executed by the docs build, their command lines are not). The fenced code
blocks are read as a shell would (line continuations, comments, `&&`,
quoted `--wrap '...'` commands inside them). Each `gdc ...` line is parsed
by the gdc parser itself (nothing runs); each `python -m MODULE ...` line by
the module's own flags, in a fresh interpreter (absl mains: their flags and
--config overrides parsed, then exit before main; other mains: `--help`).
The README's convention is checked too: the install block activates the
virtualenv, and no later block names `.venv/bin/` or the system `python3`;
and its relative links (into docs/) name files that exist.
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
README = REPO / "README.md"
# The README and the docs' Markdown pages, not the build.
PAGES = [README, *sorted((REPO / "docs").glob("*.md")),
         *sorted((REPO / "docs" / "usage").glob("*.md")),
         *sorted((REPO / "docs" / "guides").glob("*.md"))]
# Modules of the standard library or of tools that the pages run but this test does not parse.
NOT_PARSED = {"venv", "pytest", "sphinx"}
# Fenced blocks read as shell commands (the docs write their commands in `text` blocks too);
# not `{code-cell}` (a guide's Python, executed by the docs build) nor `yaml`, `python`, ...
SHELL_BLOCKS = ("", "sh", "bash", "shell", "console", "text")
# pyproject.toml's optional dependencies: extra → requirements.
EXTRAS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
MARKDOWN_LINK = re.compile(r"\]\(([^)\s]+)\)")


def page_name(page: Path) -> str:
  return page.relative_to(REPO).as_posix()


def code_blocks(text: str) -> list[tuple[str, str]]:
  """(info string, body) of every fenced code block: "bash", "", "{code-cell} ipython3", ..."""
  return re.findall(r"^```([^`\n]*)\n(.*?)^```[ \t]*$", text, re.MULTILINE | re.DOTALL)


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


def page_commands(page: Path) -> list[list[str]]:
  """The commands of a page's shell blocks; `.venv/bin/gdc` reads as `gdc`, and so on."""
  return [[Path(c[0]).name, *c[1:]]
          for lang, body in code_blocks(page.read_text(encoding="utf-8"))
          if lang.strip() in SHELL_BLOCKS for c in shell_commands(body)]


def gdc_commands(pages=tuple(PAGES)) -> list[tuple[str, list[str]]]:
  """(page, the arguments of `gdc`) of each `gdc ...` line."""
  return [(page_name(page), c[1:]) for page in pages for c in page_commands(page)
          if c[0] == "gdc"]


def module_commands(pages=tuple(PAGES)) -> list[list[str]]:
  """[MODULE, args...] of each `python -m MODULE args` (also python3, after `nice -n N`)."""
  found = []
  for page in pages:
    for c in page_commands(page):
      if c[:2] == ["nice", "-n"]:
        c = c[3:]
      if len(c) > 2 and c[0] in ("python", "python3") and c[1] == "-m":
        found.append(c[2:])
  return found


def test_the_pages_have_the_commands_this_test_reads():
  readme_modules = {c[0] for c in module_commands([README])}
  assert {"experiments.ablate_losses", "pytest", "sphinx"} <= readme_modules
  assert {"restore"} <= {c[0] for _, c in gdc_commands([README])}
  gdc = {c[0] for _, c in gdc_commands()}
  assert {"restore", "mesh", "displace", "shade", "app", "blender-addon"} <= gdc
  modules = {c[0] for c in module_commands()}
  assert {"experiments.ablate_losses", "pytest", "experiments.train", "data_gen.make_dataset",
          "data_gen.pack", "experiments.release", "experiments.evaluate",
          "gdc_jax.apps.app", "benchmarks.run"} <= modules
  assert ["data_gen.make_dataset", "--merge", "/shared/paper"] in module_commands()  # in --wrap
  pages = {page_name(p) for p in PAGES}
  assert {"README.md", "docs/index.md", "docs/usage/gdc.md", "docs/training.md",
          "docs/guides/scaling_out.md"} <= pages
  assert not any("_build" in p for p in pages)


def test_one_convention_activate_once_after_the_install():
  """The README only: the docs' pages name `.venv/bin/...` where they stand alone."""
  blocks = [body for lang, body in code_blocks(README.read_text(encoding="utf-8"))
            if lang in SHELL_BLOCKS]
  install = blocks[0]
  assert "python3 -m venv .venv" in install and "source .venv/bin/activate" in install
  for body in blocks[1:]:
    assert ".venv/bin/" not in body and "python3 " not in body, body


def test_the_readme_keeps_the_commands_ci_runs():
  """.ci/run runs the README's test command, and the README's main job is the issue's."""
  commands = page_commands(README)
  assert ["python", "-m", "pytest", "-q"] in commands
  assert ["python", "-m", "experiments.ablate_losses", "--config",
          "experiments/configs/ablation_tiny.py", "--workdir", "runs/ablation_tiny"] in commands


@pytest.mark.parametrize("page,argv", gdc_commands(), ids=lambda x: x if isinstance(x, str)
                         else " ".join(x))
def test_each_gdc_line_parses(page, argv):
  args = cli.build_parser(main.COMMANDS).parse_args(argv)
  assert args.command == argv[0], page


def test_each_pip_install_names_extras_that_exist():
  named = []
  for page in PAGES:
    for c in page_commands(page):
      if c[:2] in (["python", "-m"], ["python3", "-m"]):
        c = c[2:]
      if c[:2] == ["pip", "install"]:
        named += [(page_name(page), extra) for arg in c if arg.startswith(".[")
                  for extra in arg[2:-1].split(",")]
  assert {extra for _, extra in named} >= {"test", "baselines", "data", "docs", "app"}
  unknown = [(page, extra) for page, extra in named if extra not in EXTRAS]
  assert not unknown, unknown


@pytest.mark.parametrize("page", PAGES, ids=page_name)
def test_the_python_blocks_are_valid_python(page):
  for lang, body in code_blocks(page.read_text(encoding="utf-8")):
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


# Modules the pages run that come from an extra the README's test install leaves out.
FROM_EXTRA = {"sphinx": "docs"}


def test_modules_the_pages_run_but_do_not_parse_exist():
  import importlib.util  # pylint: disable=g-import-not-at-top
  for name in {c[0] for c in module_commands()} & NOT_PARSED:
    if name in FROM_EXTRA:  # installed by `pip install -e '.[docs]'`, which the page says
      assert any(re.match(rf"{name}\b", dep) for dep in EXTRAS[FROM_EXTRA[name]]), name
    else:
      assert importlib.util.find_spec(name) is not None, name


@pytest.mark.parametrize("page", PAGES, ids=page_name)
def test_inline_gdc_and_python_m_commands_name_what_exists(page):
  """The commands quoted in the text (`gdc mesh x.npy ...`, `python -m experiments.evaluate`)."""
  import importlib.util  # pylint: disable=g-import-not-at-top
  parser = cli.build_parser(main.COMMANDS, only="")
  subcommands = next(a for a in parser._actions  # pylint: disable=protected-access
                     if isinstance(a, argparse._SubParsersAction)).choices  # pylint: disable=protected-access
  prose = re.sub(r"^```.*?^```[ \t]*$", "", page.read_text(encoding="utf-8"),
                 flags=re.MULTILINE | re.DOTALL)
  for span in re.findall(r"`([^`\n]+)`", prose):
    for name in re.findall(r"^gdc ([a-z][\w-]*)", span):
      assert name in subcommands, f"`{span}`"
    for name in re.findall(r"\bpython3? -m ([\w.]+)", span):
      assert importlib.util.find_spec(name) is not None, f"`{span}`"


@pytest.mark.parametrize("page", PAGES, ids=page_name)
def test_relative_links_name_files_that_exist(page):
  """The README's links into docs/ (and each page's links and images) read on GitHub."""
  links = [t for t in MARKDOWN_LINK.findall(page.read_text(encoding="utf-8"))
           if "://" not in t and not t.startswith(("#", "mailto:"))]
  if page == README:
    assert len([t for t in links if t.startswith("docs/")]) >= 8, links
  broken = [t for t in links if not (page.parent / t.split("#")[0]).exists()]
  assert not broken, f"{page_name(page)}: links to missing files: {broken}"
