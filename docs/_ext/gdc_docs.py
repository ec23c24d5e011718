"""The docs' own checks and one docstring transform (a Sphinx extension, docs/conf.py).

Checks (each finding is a Sphinx warning, so ``sphinx -W`` fails the build):

* every public name of every module of ``gdc_jax``, ``data_gen`` and
  ``experiments`` (PACKAGES) has a docstring of its own
  (:func:`missing_docstrings`): modules, the functions and classes defined in
  a module (those of ``__all__`` where it has one), and the public methods and
  properties of those classes; an ml_collections config of
  experiments/configs/ needs its module docstring only (its one function is
  ``get_config()``);
* every module of PACKAGES has a page in the API reference (an
  ``automodule``, a ``py:module`` or a row of ``gdc-source-table`` in
  docs/api/): a new module cannot go unlisted.

A module that defines absl flags when it is imported (a main: experiments.train
and experiments.ablate_losses both define ``--workdir`` and ``--config``;
data_gen.make_dataset and experiments.tune_refine both ``--out``) is never
imported by the checks, which may run in one process with any of them (the
tests): they read its docstrings from its source
(:func:`defines_flags_on_import`). On the API pages the mains of
experiments/ are rows of ``.. gdc-source-table::``, which reads the first line
of a docstring the same way; the data_gen mains, whose flags no other module
of the Sphinx process defines, are autodoc'd.

Broken cross-references to ``gdc_jax`` names are caught by nitpicky mode
(conf.py).

Transform: the docstrings are Unicode prose that writes formulas as they
read (``|h − h_g| ≤ 0.5``, ``Φ = 0.5·tanh(·)``) and aligns terms on indented
lines under a paragraph. reStructuredText would misread some of it (``|x|``
as a substitution, an aligned table as a broken list); the transform escapes
those characters and shows a block that RST still cannot read as a literal
block, line for line as written (:func:`literal_formula_blocks`). The
docstrings are not rewritten; Google-style sections (Args:, Returns:, ...)
are left to napoleon.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import inspect
import pkgutil
import re
from pathlib import Path
from typing import Any, Iterator

PACKAGE = "gdc_jax"
# The packages of the API reference: the library, and the checkout's dataset generator and
# experiments (not in the wheel).
PACKAGES = ("gdc_jax", "data_gen", "experiments")
# Modules whose docstring check is the module docstring alone: the configs, each a get_config().
MODULE_DOC_ONLY = ("experiments.configs.",)
# Public names that had no docstring when the check came in (issue 29's report: 24 of gdc_jax,
# all since written). The list may only shrink: a name on it that has a docstring now is a
# warning too, so the entry is removed with the fix. Every other public name needs one.
KNOWN_MISSING: frozenset[str] = frozenset()
# Modules that are not importable Python of the package (the Blender add-on runs inside Blender).
SKIP_MODULES = ("gdc_jax.apps.blender_addon",)

# napoleon's Google-style section headers: their indented bodies are napoleon's.
SECTION_HEADERS = {
    "args", "arguments", "attention", "attributes", "caution", "danger", "error", "example",
    "examples", "hint", "important", "keyword args", "keyword arguments", "methods", "note",
    "notes", "other parameters", "parameters", "return", "returns", "raise", "raises",
    "references", "see also", "tip", "todo", "warning", "warnings", "warns", "yield", "yields",
}
_BULLET = re.compile(r"^\s*([-*+•]|\d+[.)]|\(\d+\))\s")
_FIELD = re.compile(r"^\s*:[^:]+:")


def package_modules(package: str = PACKAGE) -> list[str]:
  """Every module of `package`, itself included, sorted; SKIP_MODULES left out.

  Imports the package and its subpackages, not its other modules.
  """
  root = importlib.import_module(package)
  names = [package] + [m.name for m in pkgutil.walk_packages(root.__path__, package + ".")]
  return sorted(n for n in names if not n.startswith(SKIP_MODULES))


def all_modules() -> list[str]:
  """Every module of every package of PACKAGES, in that order."""
  return [name for package in PACKAGES for name in package_modules(package)]


@functools.lru_cache(maxsize=None)
def _source_tree(modname: str) -> ast.Module:
  """The parsed source of module `modname`, found without importing it (only its packages).

  Cached: the checks ask for a module's tree several times (flags, main guard, docstrings).
  """
  origin = importlib.util.find_spec(modname).origin
  return ast.parse(Path(origin).read_text(encoding="utf-8"), origin)


def _is_main_guard(node: ast.stmt) -> bool:
  """Whether `node` is ``if __name__ == "__main__":``."""
  test = getattr(node, "test", None)
  return (isinstance(node, ast.If) and isinstance(test, ast.Compare)
          and isinstance(test.left, ast.Name) and test.left.id == "__name__")


def _is_main(modname: str) -> bool:
  """Whether module `modname` runs as a program (it has ``if __name__ == "__main__":``)."""
  return any(_is_main_guard(node) for node in _source_tree(modname).body)


def defines_flags_on_import(modname: str) -> bool:
  """Whether importing `modname` defines absl flags: a ``DEFINE_*`` call outside a function,
  a class and the ``if __name__ == "__main__":`` block (read from the source)."""
  pending = [node for node in _source_tree(modname).body if not _is_main_guard(node)]
  while pending:
    node = pending.pop()
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
      continue
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
        and node.func.attr.startswith("DEFINE")):
      return True
    pending.extend(ast.iter_child_nodes(node))
  return False


def _missing_from_source(modname: str, members: bool) -> list[str]:
  """missing_docstrings of one module, read from its source (nothing imported)."""
  tree = _source_tree(modname)
  is_program = _is_main(modname)
  missing = [] if (ast.get_docstring(tree) or "").strip() else [modname]
  if not members:
    return missing
  for node in tree.body:
    if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
      continue
    if node.name.startswith("_") or (node.name == "main" and is_program):
      continue
    if not (ast.get_docstring(node) or "").strip():
      missing.append(f"{modname}.{node.name}")
    if isinstance(node, ast.ClassDef):
      missing += [f"{modname}.{node.name}.{item.name}" for item in node.body
                  if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef))
                  and not item.name.startswith("_")
                  and not (ast.get_docstring(item) or "").strip()]
  return missing


def _own_doc(obj: Any) -> str:
  """The object's own docstring; '' for the ones Python writes (dataclass, NamedTuple)."""
  doc = obj.__doc__ if isinstance(obj.__doc__, str) else ""
  name = getattr(obj, "__name__", "")
  if inspect.isclass(obj) and doc.startswith(f"{name}("):  # dataclass / NamedTuple signature
    return ""
  return doc.strip()


def _public_members(module) -> Iterator[tuple[str, Any]]:
  """(name, object) of the functions and classes that `module` defines and makes public."""
  names = getattr(module, "__all__", None)
  for name, obj in vars(module).items():
    if names is not None and name not in names:
      continue
    if names is None and name.startswith("_"):
      continue
    if not (inspect.isfunction(obj) or inspect.isclass(obj)):
      continue
    if getattr(obj, "__module__", None) != module.__name__ and names is None:
      continue  # imported from elsewhere: documented where it is defined
    yield name, obj


def _public_methods(cls) -> Iterator[tuple[str, Any]]:
  """(name, object) of the public methods and properties that `cls` itself defines."""
  # NamedTuple and dataclass fields are documented by the class (a field's default may be a
  # function, as Baseline.available's).
  fields = set(getattr(cls, "_fields", ())) | set(getattr(cls, "__dataclass_fields__", {}))
  for name, obj in vars(cls).items():
    if name.startswith("_") or name in fields:
      continue
    if isinstance(obj, (staticmethod, classmethod)):
      obj = obj.__func__
    if inspect.isfunction(obj) or isinstance(obj, property):
      yield name, obj


def missing_docstrings(modules: list[str] | None = None) -> list[str]:
  """'module.name' of each public module, function, class, method or property without a docstring.

  A method that overrides one with a docstring inherits it (as autodoc shows
  it), so only new public methods need their own; a program's ``main(argv)``
  is documented by its module docstring (its usage). `modules` defaults to
  all_modules(); one that defines absl flags on import, or a config
  (MODULE_DOC_ONLY), is read from its source and not imported.
  """
  missing = []
  for modname in modules if modules is not None else all_modules():
    doc_only = modname.startswith(MODULE_DOC_ONLY)
    if doc_only or defines_flags_on_import(modname):
      missing += _missing_from_source(modname, members=not doc_only)
      continue
    module = importlib.import_module(modname)
    if not _own_doc(module):
      missing.append(modname)
    is_program = _is_main(modname)
    for name, obj in _public_members(module):
      if name == "main" and is_program:
        continue  # a program's main(argv) is what its module docstring (its usage) describes
      if not _own_doc(obj):
        missing.append(f"{modname}.{name}")
      if inspect.isclass(obj):
        for meth_name, meth in _public_methods(obj):
          doc = _own_doc(meth) or (inspect.getdoc(getattr(obj, meth_name, None)) or "").strip()
          if not doc:
            missing.append(f"{modname}.{name}.{meth_name}")
  return missing


def docstring_findings() -> list[str]:
  """The docstring check's findings, one sentence each: missing docstrings, stale KNOWN_MISSING."""
  missing = missing_docstrings()
  found = [f"{name} has no docstring (every public name of {', '.join(PACKAGES)} needs one)"
           for name in missing if name not in KNOWN_MISSING]
  found += [f"{name} has a docstring now: remove it from KNOWN_MISSING in docs/_ext/gdc_docs.py"
            for name in sorted(KNOWN_MISSING - set(missing))]
  return found


def _logger():
  from sphinx.util import logging  # pylint: disable=g-import-not-at-top  (tests run without Sphinx)

  return logging.getLogger(__name__)


def _check_docstrings(app) -> None:
  for finding in docstring_findings():
    _logger().warning("gdc_docs: %s", finding, type="gdc_docs", subtype="docstring")


def _check_api_pages(app, env) -> None:
  documented = set(env.get_domain("py").modules)
  for name in all_modules():
    if name not in documented:
      _logger().warning("gdc_docs: module %s has no page in the API reference (add an automodule, "
                     "or a gdc-source-table row, to docs/api/)", name, type="gdc_docs",
                     subtype="coverage")


def _indent(line: str) -> int:
  return len(line) - len(line.lstrip())


_INLINE_LITERAL = re.compile(r"(``.+?``)")
_ROLE = re.compile(r":[\w:.+-]+:`[^`]*`")
_DEFAULT_ROLE = re.compile(r"(?<![`:\w])`([^`]+)`(?![`_])")
_SUBSTITUTION_BAR = re.compile(r"(?<!\\)\|")
_TRAILING_UNDERSCORE = re.compile(r"(?<=\w)_(?=$|[\s.,;:)\]}'\"])")
_OPEN_STARS = re.compile(r"(?<![\w*\\])(\*{1,2})(?=\w)")


def escape_prose(line: str) -> str:
  """Escapes what RST would misread in a line of Unicode prose, outside ``literals`` and roles.

  ``|x|`` (an absolute value, not a substitution), ``word_`` (a trailing
  underscore, not a hyperlink reference) and an unclosed ``*``/``**`` (as in
  ``**kwargs``, not emphasis) keep their plain meaning.
  """
  parts = re.split(r"(``.+?``|:[\w:.+-]+:`[^`]*`|`[^`]+`_{0,2})", line)
  for k in range(0, len(parts), 2):
    text = parts[k]
    text = _SUBSTITUTION_BAR.sub(r"\\|", text)
    text = _TRAILING_UNDERSCORE.sub(r"\\_", text)
    out, pos = [], 0
    for match in _OPEN_STARS.finditer(text):
      stars = match.group(1)
      closer = re.search(r"(?<=\w)" + re.escape(stars) + r"(?!\w)", text[match.end():])
      if closer is None:
        out.append(text[pos:match.start()] + "\\*" * len(stars))
        pos = match.end()
    text = "".join(out) + text[pos:]
    parts[k] = text
  return "".join(parts)


def _rst_is_clean(block: list[str]) -> bool:
  """Whether docutils parses `block` alone without a warning (Sphinx roles read as literals)."""
  import io  # pylint: disable=g-import-not-at-top
  from docutils.core import publish_doctree  # pylint: disable=g-import-not-at-top

  def plain(line: str) -> str:  # roles, and `x` (default_role), as literals: no Sphinx here
    line = _ROLE.sub(lambda m: "``" + m.group(0).split("`")[1] + "``", line)
    return _DEFAULT_ROLE.sub(r"``\1``", line)

  text = "\n".join(plain(line) for line in block)
  stream = io.StringIO()
  publish_doctree(text, settings_overrides={"report_level": 2, "halt_level": 5,
                                            "warning_stream": stream})
  return not stream.getvalue()


def _blocks(lines: list[str]) -> list[tuple[int, int]]:
  """[start, end) of the runs of non-blank lines."""
  out, i, n = [], 0, len(lines)
  while i < n:
    if not lines[i].strip():
      i += 1
      continue
    j = i
    while j < n and lines[j].strip():
      j += 1
    out.append((i, j))
    i = j
  return out


def _is_section_header(line: str) -> bool:
  stripped = line.strip()
  return stripped.endswith(":") and stripped[:-1].lower() in SECTION_HEADERS


_TERM_LINE = re.compile(r"^\s*[\w\[\]().,*'\"`/<> -]+?:(\s|$)")


def _literal(block: list[str], indent: int) -> list[str]:
  """`block` as a plain-text code block at `indent`, its lines as written (no highlighting)."""
  return [" " * indent + ".. code-block:: text", ""] + ["  " + line for line in block]


def _as_rst(block: list[str], indent: int) -> list[str]:
  """The escaped block if RST reads it cleanly, else the block as a literal block."""
  escaped = [escape_prose(line) for line in block]
  return escaped if _rst_is_clean(escaped) else _literal(block, indent)


def _prose_block(block: list[str], indent: int) -> list[str]:
  """A run of lines at paragraph level: as RST if clean, else split into prose and a literal tail."""
  escaped = [escape_prose(line) for line in block]
  if _rst_is_clean(escaped):
    return escaped
  top = [line for line in block if _indent(line) == indent]
  if all(_BULLET.match(line) or _TERM_LINE.match(line) for line in top):
    return _literal(block, indent)  # "name: description" items with hanging indents, as written
  cut = next((k for k, line in enumerate(block) if k and (_indent(line) > indent
                                                          or _BULLET.match(line))), len(block))
  head, tail = block[:cut], block[cut:]
  out = _as_rst(head, indent)
  if tail:
    out += [""] + _as_rst(tail, indent)
  return out


def literal_formula_blocks(lines: list[str]) -> list[str]:
  """The docstring with RST's misreadings escaped and every unparsable block made literal.

  The docstrings are Unicode prose with formulas and aligned tables on
  indented lines. Outside the Google-style sections (Args:, Returns:, ...,
  which napoleon reads, escaped only) and outside literal blocks, each run of
  non-blank lines is escaped (:func:`escape_prose`) and checked: a run that
  RST cannot read cleanly (a hanging indent, an aligned table right under a
  paragraph) keeps its prose as prose and shows the rest as a literal block,
  its lines as written. An indented run under a paragraph (a formula, an
  aligned table, code) is a literal block unless it is a list.
  """
  out: list[str] = []
  section_indent = None  # inside a napoleon section while its body is deeper than this
  literal_indent = None  # inside a literal block while deeper than this
  prose_indent = 0  # indent of the last paragraph-level run
  section_literal = False  # the current section's body is shown as written
  prev_end = 0
  for start, end in _blocks(lines):
    out.extend(lines[prev_end:start])  # the blank lines between
    prev_end = end
    block = lines[start:end]
    indent = min(_indent(line) for line in block)
    if literal_indent is not None and indent > literal_indent:
      out.extend(block)
      continue
    literal_indent = None
    if section_indent is not None and indent > section_indent:
      out.extend(("  " + line) if section_literal else escape_prose(line) for line in block)
      continue
    section_indent = None
    if block[0].lstrip().startswith(".. "):  # a directive: RST as written
      out.extend(block)
      literal_indent = indent
      continue
    if indent > prose_indent and not _is_section_header(block[0]):
      # Under a paragraph: a formula, a table or code, unless it is a clean list.
      if _BULLET.match(block[0]):
        # A list under a paragraph, moved to the paragraph's indent: the same list, and not
        # read as the body of a code block just above it.
        dedented = [line[indent - prose_indent:] for line in block]
        out.extend(_as_rst(dedented, prose_indent))
      else:
        out.extend(_literal(block, prose_indent))  # at the paragraph's indent: no block quote
      continue
    prose_indent = indent
    # A section header may open the run, or end a paragraph without a blank line before it.
    head = [k for k, line in enumerate(block) if _is_section_header(line)
            and _indent(line) == indent]
    prose, section = (block[:head[0]], block[head[0]:]) if head else (block, [])
    if prose:
      out.extend(_prose_block(prose, indent))
      if prose[-1].rstrip().endswith("::"):
        literal_indent = indent
      if section:
        out.append("")
    if section:
      section_indent = indent
      body = section[1:]
      # napoleon reads a Returns/Yields body "name: text" as "type: text": keep such a body
      # (a dict's keys, one per line) as written.
      section_literal = (section[0].strip().lower() in ("returns:", "yields:") and bool(body)
                         and (_TERM_LINE.match(body[0]) is not None
                              or body[0].lstrip().startswith("{")))
      if section_literal:
        out.extend(section[:1] + [" " * _indent(body[0]) + ".. code-block:: text", ""]
                   + ["  " + line for line in body])
      else:
        out.extend(section[:1] + [escape_prose(line) for line in body])
  out.extend(lines[prev_end:])
  return out


def module_summary(name: str) -> str:
  """The first line of module `name`'s docstring, escaped for RST."""
  from sphinx.util.docstrings import prepare_docstring  # pylint: disable=g-import-not-at-top

  lines = prepare_docstring(importlib.import_module(name).__doc__ or "")
  return escape_prose(lines[0].strip()) if lines else ""


def source_summary(name: str) -> str:
  """The first line of module `name`'s docstring, read from its source (not imported), escaped."""
  lines = (ast.get_docstring(_source_tree(name)) or "").strip().splitlines()
  return escape_prose(lines[0].strip()) if lines else ""


def source_table_modules(text: str) -> list[str]:
  """The modules listed by the ``.. gdc-source-table::`` directives of an RST page's `text`."""
  names = []
  for block in re.findall(r"^\.\. gdc-source-table::[^\n]*\n((?:[ \t]*\n|[ \t]+\S[^\n]*\n)*)",
                          text + "\n", flags=re.M):
    names += [line.strip() for line in block.splitlines()
              if line.strip() and not line.strip().startswith(":")]
  return names


def _source_table_directive():
  from docutils.parsers.rst import directives  # pylint: disable=g-import-not-at-top
  from sphinx.util.docutils import SphinxDirective  # pylint: disable=g-import-not-at-top

  class SourceTable(SphinxDirective):
    """``.. gdc-source-table::`` with one module per line, never imported (absl mains, configs).

    A row per module: its command (``python -m name``) or its file (a config),
    a ``py:module`` target (so :mod: links resolve, and the module counts as
    documented), and the first line of its docstring, read from the source.
    """

    has_content = True
    option_spec = {"widths": directives.unchanged}

    def run(self):
      rows = [".. list-table::", f"   :widths: {self.options.get('widths', '36 64')}",
              "   :class: gdc-module-table", ""]
      for full in (line.strip() for line in self.content if line.strip()):
        is_command = _is_main(full) and not full.startswith(MODULE_DOC_ONLY)
        label = f"python -m {full}" if is_command else full.replace(".", "/") + ".py"
        rows += [f"   * - .. py:module:: {full}", "",
                 f"       ``{label}``",
                 f"     - {source_summary(full)}"]
      context = self.env.ref_context.get("py:module")
      try:
        return self.parse_text_to_nodes("\n".join(rows))
      finally:  # py:module sets the page's current module: leave it as it was
        if context is None:
          self.env.ref_context.pop("py:module", None)
        else:
          self.env.ref_context["py:module"] = context

  return SourceTable


def markdown_title(path: Path) -> str:
  """The first '# ' heading of a Markdown file, escaped for RST ('' if it has none)."""
  for line in path.read_text(encoding="utf-8").splitlines():
    if line.startswith("# "):
      return escape_prose(line[2:].strip())
  return ""


def _file_table_directive():
  from sphinx.util.docutils import SphinxDirective  # pylint: disable=g-import-not-at-top

  class FileTable(SphinxDirective):
    """``.. gdc-file-table:: GLOB``: the files of the checkout that match GLOB, with their titles.

    GLOB is relative to the repository root (the folder above docs/); a
    Markdown file's title is its first '# ' heading. For notes outside docs/
    (experiments/studies/), which Sphinx does not build as pages.
    """

    required_arguments = 1

    def run(self):
      root = Path(self.env.srcdir).parent
      rows = [".. list-table::", "   :widths: 40 60", "   :class: gdc-module-table", ""]
      for path in sorted(root.glob(self.arguments[0])):
        self.env.note_dependency(str(path))
        rows += [f"   * - ``{path.relative_to(root).as_posix()}``",
                 f"     - {markdown_title(path)}"]
      if len(rows) == 4:
        raise self.error(f"gdc-file-table: no file matches {self.arguments[0]!r}")
      return self.parse_text_to_nodes("\n".join(rows))

  return FileTable


def _module_table_directive():
  from sphinx.util.docutils import SphinxDirective  # pylint: disable=g-import-not-at-top

  class ModuleTable(SphinxDirective):
    """``.. gdc-module-table::`` with one module per line: a table of links and first lines.

    (autosummary cuts a summary at the first '. ', which these docstrings
    use inside a line: "its Fig. 2", "Eq. 8–9".)
    """

    has_content = True

    def run(self):
      rows = [".. list-table::", "   :widths: 22 78", "   :class: gdc-module-table", ""]
      for full in (line.strip() for line in self.content if line.strip()):
        rows += [f"   * - :mod:`{full.rsplit('.', 1)[-1]} <{full}>`",
                 f"     - {module_summary(full)}"]
      return self.parse_text_to_nodes("\n".join(rows))

  return ModuleTable


def _process_docstring(app, what, name, obj, options, lines) -> None:
  lines[:] = literal_formula_blocks(list(lines))


def _skip_member(app, what, name, obj, skip, options):
  """Leaves out NamedTuple fields (documented by their class) and their 'Alias for field' text."""
  doc = getattr(obj, "__doc__", None)
  if isinstance(doc, str) and doc.startswith("Alias for field number"):
    return True
  return None


def setup(app):
  """Registers the checks and the transform (before napoleon reads the docstrings)."""
  app.connect("builder-inited", _check_docstrings)
  app.connect("env-check-consistency", _check_api_pages)
  app.connect("autodoc-process-docstring", _process_docstring, priority=400)
  app.add_directive("gdc-module-table", _module_table_directive())
  app.add_directive("gdc-source-table", _source_table_directive())
  app.add_directive("gdc-file-table", _file_table_directive())
  app.connect("autodoc-skip-member", _skip_member)
  return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
