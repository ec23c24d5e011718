"""What ships: no machine paths in the repository, and a wheel that holds what restore needs.

The wheel (DESIGN.md): the gdc_jax package and, per shipped model, model.json,
the orbax params, refine.json where there is one and README.md; no scripts,
no test reports, no training logs (experiments/reports/<name>/ holds them),
no data_gen, experiments or benchmarks (they run from a checkout).
"""

import importlib.util
import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path, PurePosixPath

import pytest

from data_gen import render
from gdc_jax import errors
from gdc_jax.restoration import registry

REPO = Path(__file__).resolve().parents[1]
# An absolute path of one machine: /work/..., /tmp/..., a home folder, a mount.
ABSOLUTE_PATH = re.compile(r"(^|[\s\"'=(`])/(work|tmp|root|home|Users|mnt)/")
# Files of a model folder that are not restore's: reports, logs, scripts, orbax's marker.
NOT_SHIPPED = re.compile(r"(\.sh|\.png|/commit_success\.txt|/methods\.json|/metrics\.jsonl|"
                         r"/config\.json|/per_image\.\w+|/summary\.\w+)$")
MARKDOWN_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _repo_files() -> list[str]:
  """Tracked files and new ones git does not ignore, as in the working tree (not tests/)."""
  if shutil.which("git") is None or not (REPO / ".git").exists():
    pytest.skip("not a git checkout")
  out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                       cwd=REPO, capture_output=True, check=True).stdout.decode()
  return sorted({name for name in out.split("\0") if name and (REPO / name).is_file()})


def _text(data: bytes) -> str | None:
  """The text of a file's bytes, or None for a binary file (a NUL byte or not UTF-8)."""
  if b"\0" in data[:8192]:
    return None
  try:
    return data.decode("utf-8")
  except UnicodeDecodeError:
    return None


def _absolute_paths(name: str, text: str) -> list[str]:
  return [f"{name}:{number}: {line.strip()[:120]}"
          for number, line in enumerate(text.splitlines(), 1) if ABSOLUTE_PATH.search(line)]


def _strict_json_errors(name: str, text: str) -> list[str]:
  """Where `text` (.json, or .jsonl one object a line) is not valid JSON (NaN and ±Infinity are not)."""

  def refuse(token):
    raise ValueError(f"non-finite token {token}")

  docs = [text] if name.endswith(".json") else [l for l in text.splitlines() if l.strip()]
  found = []
  for number, doc in enumerate(docs, 1):
    try:
      json.loads(doc, parse_constant=refuse)
    except ValueError as e:
      found.append(f"{name}:{number}: {e}")
  return found


def test_no_absolute_machine_paths_in_the_repository():
  found = []
  for name in _repo_files():
    if name.startswith("tests/"):
      continue
    text = _text((REPO / name).read_bytes())
    if text is not None:
      found += _absolute_paths(name, text)
  assert not found, "absolute paths of one machine:\n" + "\n".join(found)


def test_model_readme_links_resolve():
  readmes = [REPO / "README.md", *sorted((REPO / "gdc_jax" / "weights").glob("*/README.md"))]
  broken = []
  for readme in readmes:
    for target in MARKDOWN_LINK.findall(readme.read_text(encoding="utf-8")):
      if "://" in target or target.startswith("#"):
        continue
      if not (readme.parent / target.split("#")[0]).exists():
        broken.append(f"{readme.relative_to(REPO)}: {target}")
  assert not broken, "links to missing files:\n" + "\n".join(broken)


def test_rendering_without_mitsuba_names_the_data_extra(monkeypatch):
  monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba -> ModuleNotFoundError
  with pytest.raises(ImportError, match=re.escape("pip install 'gdc_jax[data]'")) as raised:
    render.select_variant()
  assert errors.is_user_error(raised.value)  # one line from a main, no traceback


def _builds_offline() -> bool:
  """Whether this environment's setuptools can build a wheel without build isolation."""
  if importlib.util.find_spec("setuptools") is None:
    return False
  if importlib.util.find_spec("wheel") is not None:
    return True
  import setuptools  # pylint: disable=g-import-not-at-top  (only to read its version)
  major, minor = (int(part) for part in setuptools.__version__.split(".")[:2])
  return (major, minor) >= (70, 1)  # bdist_wheel moved into setuptools in 70.1


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
  """The wheel of the working tree's files (copied, so the checkout gets no build/ or egg-info)."""
  files = _repo_files()
  root = tmp_path_factory.mktemp("wheel")
  src, out = root / "src", root / "dist"
  for name in files:
    (src / name).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(REPO / name, src / name)
  isolation = ["--no-build-isolation"] if _builds_offline() else []  # else: setuptools from the index
  proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", *isolation,
                         "-w", str(out), str(src)], capture_output=True, text=True, timeout=600)
  assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
  (path,) = out.glob("gdc_jax-*.whl")
  with zipfile.ZipFile(path) as archive:
    yield archive


@pytest.mark.slow
def test_wheel_holds_the_shipped_models_and_only_what_restore_needs(wheel):
  names = [n for n in wheel.namelist() if not n.endswith("/")]
  top = {PurePosixPath(n).parts[0] for n in names}
  assert {t for t in top if not t.endswith(".dist-info")} == {"gdc_jax"}, top

  weights = {n for n in names if n.startswith("gdc_jax/weights/")}
  for model in registry.SHIPPED_MODELS:
    folder = f"gdc_jax/weights/{model}/"
    for needed in ("model.json", "README.md", "params/_METADATA", "params/_CHECKPOINT_METADATA",
                   "params/manifest.ocdbt", "params/ocdbt.process_0/manifest.ocdbt"):
      assert folder + needed in weights, f"{folder + needed} is not in the wheel"
    assert any(n.startswith(folder + "params/ocdbt.process_0/d/") for n in weights), model
  assert not [n for n in names if NOT_SHIPPED.search(n) and n.startswith("gdc_jax/weights/")]
  assert not [n for n in names if n.endswith(".sh")]
  # All and only the checkout's weight files ship: none forgotten by the package-data patterns.
  tracked = {n for n in _repo_files() if n.startswith("gdc_jax/weights/")}
  assert weights == tracked, (sorted(weights - tracked), sorted(tracked - weights))

  found = []
  for name in names:
    text = _text(wheel.read(name))
    if text is None:
      continue
    found += _absolute_paths(name, text)
    if name.endswith((".json", ".jsonl")):
      found += _strict_json_errors(name, text)
  assert not found, "\n".join(found)
  size_mb = sum(info.file_size for info in wheel.infolist()) / 2**20
  assert size_mb < 10, f"the wheel unpacks to {size_mb:.1f} MB"
