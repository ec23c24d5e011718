"""Tests of the docs site (docs/): its checks, its docstring transform, its guides, its build.

The full build (the API reference and the executed guides, warnings as
errors) is a line of .ci/run after the tests; the slow test here builds it
without executing the guides, which checks the reference and every page's
markup in a fraction of the time.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))

import gdc_docs  # pylint: disable=wrong-import-position

GUIDES = ("restore_and_look", "loss_ablation", "your_own_meshes", "scaling_out")


def test_every_public_name_has_a_docstring():
  assert gdc_docs.docstring_findings() == []


def _probe_package(tmp_path, monkeypatch, name: str, modules: dict[str, str]) -> None:
  """An importable package `name` in tmp_path with a docstring and the given module sources."""
  package = tmp_path / name
  package.mkdir()
  (package / "__init__.py").write_text('"""A probe package."""\n')
  for module, source in modules.items():
    (package / f"{module}.py").write_text(source)
  monkeypatch.syspath_prepend(str(tmp_path))


def test_the_docstring_check_finds_a_missing_docstring(tmp_path, monkeypatch):
  _probe_package(tmp_path, monkeypatch, "pkg_doc_probe", {"mod": (
      '"""A probe module."""\n\n'
      "def documented():\n  \"\"\"Has one.\"\"\"\n\n"
      "def bare():\n  return 1\n\n"
      "def _private():\n  return 2\n\n"
      "class Thing:\n  \"\"\"A class.\"\"\"\n\n  def method(self):\n    return 3\n")})
  modules = gdc_docs.package_modules("pkg_doc_probe")
  assert modules == ["pkg_doc_probe", "pkg_doc_probe.mod"]
  assert gdc_docs.missing_docstrings(modules) == ["pkg_doc_probe.mod.bare",
                                                  "pkg_doc_probe.mod.Thing.method"]


def test_every_module_has_an_api_page():
  documented = set()
  for page in (DOCS / "api").glob("*.rst"):
    text = page.read_text()
    documented |= set(re.findall(r"^\.\. (?:automodule|py:module):: (\S+)", text, flags=re.M))
    documented |= set(gdc_docs.source_table_modules(text))
  modules = gdc_docs.all_modules()
  assert {"data_gen.render", "experiments.train", "experiments.recipes.ablation",
          "experiments.configs.tiny"} <= set(modules)  # the checkout's packages too
  assert set(modules) - documented == set()


def test_a_module_that_defines_flags_is_checked_from_its_source(tmp_path, monkeypatch):
  _probe_package(tmp_path, monkeypatch, "pkg_flag_probe", {"main": (
      '"""A probe main: usage."""\n\n'
      "from absl import flags\n\n"
      '_OUT = flags.DEFINE_string("pkg_flag_probe_out", None, "Out.")\n'
      "raise ImportError('the check imported a module that defines flags')\n\n"
      "def helper():\n  return 1\n\n"
      "def main(argv):\n  return 0\n\n"
      "if __name__ == '__main__':\n  main([])\n"), "lib": (
      '"""Flags only when run."""\n\n'
      "def _define_flags():\n  from absl import flags\n  flags.DEFINE_string('x', None, 'x')\n\n"
      "if __name__ == '__main__':\n  _define_flags()\n")})
  assert gdc_docs.defines_flags_on_import("pkg_flag_probe.main")
  assert not gdc_docs.defines_flags_on_import("pkg_flag_probe.lib")
  # main(argv) of a program is documented by its module docstring; helper() needs its own.
  assert gdc_docs.missing_docstrings(["pkg_flag_probe.main"]) == ["pkg_flag_probe.main.helper"]
  assert gdc_docs.defines_flags_on_import("experiments.train")
  assert not gdc_docs.defines_flags_on_import("experiments.recipes.ablation")


def test_source_tables_list_their_modules():
  text = ("Intro.\n\n.. gdc-source-table::\n   :widths: 30 70\n\n   experiments.train\n"
          "   experiments.smoke\n\nAfter.\n\n   not.a.row\n")
  assert gdc_docs.source_table_modules(text) == ["experiments.train", "experiments.smoke"]
  assert gdc_docs.source_summary("experiments.train").startswith("Trains GDCNet")


def test_prose_escapes_keep_their_plain_meaning():
  assert gdc_docs.escape_prose("|h − h_g| ≤ 0.5") == r"\|h − h_g\| ≤ 0.5"
  assert gdc_docs.escape_prose("``|x|`` and :func:`run`") == "``|x|`` and :func:`run`"
  assert gdc_docs.escape_prose("[A-Za-z0-9_.-] only") == r"[A-Za-z0-9\_.-] only"
  assert gdc_docs.escape_prose("jit(fn, **kwargs)") == r"jit(fn, \*\*kwargs)"
  assert gdc_docs.escape_prose("a *model directory* holds") == "a *model directory* holds"


def test_an_aligned_table_under_a_paragraph_becomes_a_literal_block():
  pytest.importorskip("docutils")
  lines = ["Per image it measures:", "  psnr_db          10·log10(255² / MSE)",
           "  max_deg          the largest θ", "and more."]
  out = gdc_docs.literal_formula_blocks(lines)
  assert ".. code-block:: text" in [line.strip() for line in out]
  assert "    psnr_db          10·log10(255² / MSE)" in out  # kept as written, indented
  # Clean RST and the Google-style sections are left as they are.
  clean = ["A summary.", "", "Args:", "  x: the input, |x| ≤ 1.", "", "Returns:", "  twice x."]
  assert gdc_docs.literal_formula_blocks(clean) == [
      "A summary.", "", "Args:", r"  x: the input, \|x\| ≤ 1.", "", "Returns:", "  twice x."]


@pytest.mark.parametrize("guide", GUIDES)
def test_guides_are_text_notebooks_in_the_index(guide):
  text = (DOCS / "guides" / f"{guide}.md").read_text()
  assert text.startswith("---\njupytext:"), "a MyST notebook needs jupytext's front matter"
  assert "format_name: myst" in text and "name: python3" in text
  assert "```{code-cell} ipython3" in text  # myst-nb executes these cells
  assert f"guides/{guide}" in (DOCS / "index.md").read_text()


def test_no_ipynb_in_the_docs():
  assert [p for p in DOCS.rglob("*.ipynb") if "_build" not in p.parts] == []


@pytest.mark.slow
def test_the_docs_build_without_warnings(tmp_path):
  pytest.importorskip("myst_nb", reason="the docs extra: pip install -e '.[docs]'")
  result = subprocess.run(
      [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
       "-D", "nb_execution_mode=off", "-d", str(tmp_path / "doctrees"), str(DOCS),
       str(tmp_path / "html")],
      cwd=ROOT, capture_output=True, text=True, timeout=1200, check=False)
  assert result.returncode == 0, result.stderr[-4000:]
  html = tmp_path / "html"
  for page in ("index", "reproducing", "api/core", "api/data_gen", "api/experiments",
               *(f"guides/{g}" for g in GUIDES)):
    assert (html / f"{page}.html").is_file(), page
  assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()  # formulas render offline
