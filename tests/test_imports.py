"""The import contract (DESIGN.md): layers, no cycles, and a light `gdc --help`.

The contracts themselves are [tool.importlinter] in pyproject.toml.
"""

import subprocess
import sys
from pathlib import Path

import grimp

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


def test_gdc_help_imports_no_jax():
  code = ("import runpy, sys\nsys.argv = ['gdc', '--help']\ntry:\n"
          "  runpy.run_module('gdc_jax.apps.main', run_name='__main__')\nexcept SystemExit as e:\n"
          "  assert not e.code, e.code\n"
          "assert 'jax' not in sys.modules, 'jax imported'\n")
  proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                        timeout=120)
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert "usage: gdc" in proc.stdout
