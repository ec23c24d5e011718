"""The import contract (DESIGN.md): layers, no cycles, and a light `gdc --help` for every command.

The contracts themselves are [tool.importlinter] in pyproject.toml.
"""

import argparse
import resource
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

from gdc_jax.apps import cli
from gdc_jax.apps import main

REPO = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
  lint_imports = Path(sys.executable).parent / "lint-imports"
  proc = subprocess.run([str(lint_imports), "--no-cache"], cwd=REPO, capture_output=True,
                        text=True, timeout=300)
  assert proc.returncode == 0, proc.stdout + proc.stderr


def _find_cycle(imports: dict[str, set[str]]) -> list[str] | None:
  """One import cycle [m0, m1, ..., m0] of the graph `imports` (module → modules it imports), or None."""
  done, on_path = set(), []
  for root in sorted(imports):
    if root in done:
      continue
    on_path.append(root)
    stack = [iter(sorted(imports[root]))]
    while stack:
      module = next(stack[-1], None)
      if module is None:
        stack.pop()
        done.add(on_path.pop())
      elif module in on_path:
        return on_path[on_path.index(module):] + [module]
      elif module not in done:
        on_path.append(module)
        stack.append(iter(sorted(imports[module])))
  return None


def test_find_cycle():
  assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
  assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
  assert _find_cycle({"a": {"a"}}) == ["a", "a"]


def test_no_import_cycles_between_gdc_jax_modules():
  # grimp counts function-local imports too (DESIGN.md: no cycles, local imports included).
  graph = grimp.build_graph("gdc_jax", include_external_packages=False)
  imports = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
  # The root package imports restoration.registry: nothing inside may import the root back.
  assert not graph.find_modules_that_directly_import("gdc_jax")
  cycle = _find_cycle(imports)
  assert cycle is None, "import cycle: " + " -> ".join(cycle)


# The subcommands of `gdc` (its own and those gdc_jax.apps.main adds), from the parser itself.
_SUBCOMMANDS = sorted(next(a for a in cli.build_parser(main.COMMANDS, only="")._actions
                           if isinstance(a, argparse._SubParsersAction)).choices)  # pylint: disable=protected-access
HELP_CPU_S = 0.5  # the promise: every `gdc ... --help` under half a second
# Commands whose help may import numpy (none: gdc app's flags live in apps.app_flags).
_HELP_WITH_NUMPY: dict[str, float] = {}


def _help_run(argv: list[str]) -> tuple[subprocess.CompletedProcess, float]:
  """`gdc ARGV` in a fresh interpreter, printing its heavy imports: (process, CPU seconds used).

  CPU time (user + system of the child), not wall time: a busy machine (2 cores, a training
  beside the tests) stretches the wall time of anything, not the work a command does.
  """
  code = ("import runpy, sys\n"
          f"sys.argv = ['gdc'] + {argv!r}\n"
          "try:\n"
          "  runpy.run_module('gdc_jax.apps.main', run_name='__main__')\n"
          "except SystemExit as e:\n"
          "  assert not e.code, e.code\n"
          "print('HEAVY', sorted(m for m in ('jax', 'numpy', 'gradio') if m in sys.modules))\n")
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                        timeout=120)
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  return proc, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


@pytest.mark.parametrize("argv", [["--help"], ["--version"]] + [[c, "--help"] for c in _SUBCOMMANDS],
                         ids=" ".join)
def test_gdc_help_is_quick_and_imports_no_jax(argv):
  proc, cpu_s = _help_run(argv)
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert ("usage: gdc" in proc.stdout) if "--help" in argv else proc.stdout.startswith("gdc ")
  heavy = proc.stdout.rsplit("HEAVY", 1)[1]
  assert "jax" not in heavy.replace("numpy", ""), f"gdc {' '.join(argv)} imports jax"
  if argv[0] not in _HELP_WITH_NUMPY:
    assert "numpy" not in heavy, f"gdc {' '.join(argv)} imports numpy"
  limit = _HELP_WITH_NUMPY.get(argv[0], HELP_CPU_S)
  assert cpu_s < limit, f"gdc {' '.join(argv)} took {cpu_s:.2f} s of CPU"


def test_every_subcommand_is_checked():
  assert {"restore", "mesh", "displace", "shade", "app"} <= set(_SUBCOMMANDS)
