"""gdc_jax.apps.blender (`gdc blender-addon`) and the add-on it writes, in a real Blender.

The slow test runs `blender -b --factory-startup --python tests/blender_session.py`
(Debian 12's Blender 3.4; .ci/run installs it) and is skipped, with the
reason, where there is no `blender`; GDC_TEST_BPY_PYTHON=PYTHON runs it in
another Blender instead, a Python with Blender as a module (`pip install
bpy==4.5.*` in a venv of its own: the current LTS). It installs the zip that
`gdc blender-addon` writes into a temporary user folder (never the user's own
Blender configuration). The UI test also needs xvfb-run;
GDC_BLENDER_SCREENSHOT=PATH copies its screenshot there (docs/usage/blender.md's
docs/blender.png).
"""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

import gdc_jax
from gdc_jax.apps import blender
from gdc_jax.files import formats

REPO = Path(__file__).resolve().parents[1]
BLENDER = shutil.which("blender")
GDC = Path(sys.executable).with_name("gdc")
ADDON_SOURCE = REPO / "gdc_jax" / "apps" / "blender_addon" / "gdc_restore.py"
# What the add-on may import: Blender's modules and the standard library (never gdc_jax or jax).
BLENDER_MODULES = {"bpy", "bpy_extras", "bmesh"}
# The terrace measure (terrace_energy) of the lit render of the 8-bit PNG over that of its restored
# EXR. Measured in Blender 3.4.1 (Debian 12), 128², 16 samples, direct light: ~100 (bump and
# Displace modifier together; the modifier alone ~40); the margin leaves room for other Blenders.
TERRACE_RATIO_MIN = 20.0
BORDER_PX = 8  # the plane's edge against the black background is not a terrace
HEIGHT_ATOL = 1e-5  # restored heights, 0..1 of full scale: Blender's EXR against gdc_jax.restore


def terraced(height: int, width: int, levels: float, seed: int = 0) -> np.ndarray:
  """uint8 [height, width]: a ramp along x with a low bump, `levels` gray levels high (wide
  terraces: about width / levels pixels each)."""
  y, x = np.mgrid[0:height, 0:width] / (max(height, width) - 1.0)
  rng = np.random.default_rng(seed)
  cx, cy = rng.uniform(0.3, 0.7, size=2)
  h = (100.0 + levels * x + 0.3 * levels * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.08))
  return np.round(h).astype(np.uint8)


def terrace_energy(rendered: np.ndarray) -> float:
  """Mean squared second difference along x (the slope) of a render's luminance [H, W, C],
  inside a border of BORDER_PX."""
  luminance = rendered[BORDER_PX:-BORDER_PX, BORDER_PX:-BORDER_PX, :3].mean(axis=-1)
  return float(np.mean(np.diff(luminance, n=2, axis=1) ** 2))


def blender_pixels(path: Path, size: list[int]) -> np.ndarray:
  """The first channel of an image dumped by blender_session.dump_pixels, rows top-down."""
  width, height = size
  return np.fromfile(path, np.float32).reshape(height, width, 4)[::-1, :, 0]


# ----------------------------------------------------------------------------
# gdc blender-addon: the files it writes


def test_the_addon_imports_only_blender_and_the_standard_library():
  tree = ast.parse(ADDON_SOURCE.read_text(encoding="utf-8"))
  names = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
           for alias in node.names}
  names |= {node.module.split(".")[0] for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module}
  assert names - BLENDER_MODULES <= set(sys.stdlib_module_names), names


def test_zip_is_a_legacy_addon_and_an_extension_with_one_version(tmp_path):
  path = blender.write_addon(tmp_path / "addon.zip", "/opt/gdc/bin/gdc")
  with zipfile.ZipFile(path) as archive:
    assert sorted(archive.namelist()) == ["gdc_restore/__init__.py",
                                          "gdc_restore/blender_manifest.toml"]
    source = archive.read("gdc_restore/__init__.py").decode()
    manifest = tomllib.loads(archive.read("gdc_restore/blender_manifest.toml").decode())
  assert "GDC_WRITTEN_BY = '/opt/gdc/bin/gdc'" in source
  bl_info = ast.literal_eval(re.search(r"^bl_info = (\{.*?^\})", source, re.M | re.S).group(1))
  assert bl_info["blender"] == (3, 4, 0)
  assert manifest["version"] == ".".join(map(str, bl_info["version"]))
  assert manifest["id"] == blender.MODULE and manifest["type"] == "add-on"
  for key in ("schema_version", "name", "tagline", "maintainer", "blender_version_min", "license"):
    assert manifest[key], key
  assert len(manifest["tagline"]) <= 64 and not manifest["tagline"].endswith(".")


def test_single_file_addon_records_the_gdc_to_run(tmp_path):
  path = blender.write_addon(tmp_path / "gdc_restore.py", "C:\\gdc\\gdc.exe")
  source = path.read_text(encoding="utf-8")
  compile(source, str(path), "exec")
  assert source.count("GDC_WRITTEN_BY = 'C:\\\\gdc\\\\gdc.exe'") == 1


def test_gdc_blender_addon_command(tmp_path):
  out = tmp_path / "addon.py"
  proc = subprocess.run([sys.executable, "-m", "gdc_jax.apps.main", "blender-addon", "-o", str(out),
                         "--gdc", str(GDC)], capture_output=True, text=True, timeout=120, cwd=REPO)
  assert proc.returncode == 0, proc.stderr
  assert f"GDC_WRITTEN_BY = {str(GDC)!r}" in out.read_text(encoding="utf-8")
  assert "Install" in proc.stderr
  bad = subprocess.run([sys.executable, "-m", "gdc_jax.apps.main", "blender-addon", "-o",
                        str(tmp_path / "addon.txt")], capture_output=True, text=True, timeout=120,
                       cwd=REPO)
  assert bad.returncode == 1 and not (tmp_path / "addon.txt").exists()
  assert bad.stderr.strip().splitlines() == [
      f"gdc: error: {tmp_path / 'addon.txt'}: unsupported output format '.txt'; use one of "
      ".zip, .py"]


# ----------------------------------------------------------------------------
# In Blender


def _case_output(stdout: str, case: str) -> str:
  """What Blender printed while the case ran (between blender_session's markers)."""
  return stdout.split(f"@@case {case}\n", 1)[1].split(f"@@end {case}\n", 1)[0]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
  """Runs tests/blender_session.py once; yields (workdir, results, stdout, gray images)."""
  bpy_python = os.environ.get("GDC_TEST_BPY_PYTHON")  # another Blender: pip's bpy module
  if BLENDER is None and not bpy_python:
    pytest.skip("no blender on the PATH (.ci/run installs Debian's: apt-get install blender)")
  work = tmp_path_factory.mktemp("blender")
  grays = {"height.png": terraced(128, 128, 24.0), "import.png": terraced(48, 64, 16.0, seed=1),
           "second.png": terraced(32, 32, 8.0, seed=2)}
  for name, gray in grays.items():
    formats.write_png(work / name, gray)
  colour = np.stack([grays["second.png"], 255 - grays["second.png"], grays["second.png"]], -1)
  formats.write_png(work / "colour.png", colour)
  failing = work / "failing_gdc"
  failing.write_text("#!/bin/sh\necho 'gdc: error: the model is out to lunch' >&2\nexit 1\n")
  failing.chmod(0o755)
  read_only = work / "read_only"
  read_only.mkdir()
  read_only.chmod(0o555)
  proc = subprocess.run([sys.executable, "-m", "gdc_jax.apps.main", "blender-addon",
                         "-o", str(work / "gdc_restore.zip"), "--gdc", str(GDC)],
                        capture_output=True, text=True, timeout=120, cwd=REPO)
  assert proc.returncode == 0, proc.stderr
  user = work / "blender_user"  # Blender's user folders: the add-on installs here
  env = dict(os.environ, BLENDER_USER_CONFIG=str(user / "config"),
             BLENDER_USER_SCRIPTS=str(user / "scripts"),
             BLENDER_USER_DATAFILES=str(user / "datafiles"), PYTHONUNBUFFERED="1",
             # root writes into a 0o555 folder: then a folder of a read-only file system
             GDC_TEST_READ_ONLY="/proc" if os.geteuid() == 0 else str(read_only))
  script = str(REPO / "tests" / "blender_session.py")
  command = ([bpy_python, script] if bpy_python else
             [BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", script])
  proc = subprocess.run([*command, "--", str(work)], capture_output=True, text=True, timeout=900,
                        env=env)
  assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-4000:]
  results = json.loads((work / "results.json").read_text())
  print(f"Blender {results['blender']}: seconds {results['seconds']}")
  yield work, results, proc.stdout, grays
  read_only.chmod(0o755)


@pytest.mark.slow
def test_restoring_in_blender_swaps_in_the_restored_heights(session):
  work, results, stdout, grays = session
  assert results["cases"]["restore"] == {"result": ["FINISHED"], "error": None}
  assert results["swapped"] == {"node": "height_gdc.exr", "modifier": "height_gdc.exr",
                                "original_kept": True, "original_fake_user": True,
                                "gdc_source": "height.png"}
  assert re.search(r"Info: GDC: restored 'height\.png' \(8-bit, model default\) to "
                   r"'height_gdc\.exr' in node 'Height map' of 'Terrain', texture 'Terrain'",
                   _case_output(stdout, "restore")), _case_output(stdout, "restore")
  swapped = results["swapped.f32"]
  assert swapped["colorspace"] == "Non-Color" and Path(swapped["file"]) == work / "height_gdc.exr"
  expected = gdc_jax.restore(grays["height.png"]) / 255.0  # 0..1 of full scale
  np.testing.assert_allclose(blender_pixels(work / "swapped.f32", swapped["size"]), expected,
                             rtol=0, atol=HEIGHT_ATOL)
  again = _case_output(stdout, "restore again")
  assert results["cases"]["restore again"]["result"] == ["CANCELLED"]
  assert "is a float image already (height_gdc.exr): nothing to do" in again


@pytest.mark.slow
def test_restoring_in_blender_removes_the_terraces(session):
  work, _, _, _ = session
  before = terrace_energy(formats.read_exr(work / "before.exr"))
  after = terrace_energy(formats.read_exr(work / "after.exr"))
  print(f"terrace energy: 8-bit {before:.3e}, restored {after:.3e}, ratio {before / after:.2f}")
  assert before > TERRACE_RATIO_MIN * after, (before, after)


@pytest.mark.slow
def test_importing_a_height_map_as_a_restored_terrain(session):
  work, results, stdout, grays = session
  assert results["cases"]["import"]["result"] == ["FINISHED"]
  assert "Info: GDC: restored 'import.png' (8-bit, model default) to 'import_gdc.exr' and " \
         "displaced 'import' by it" in _case_output(stdout, "import")
  terrain = results["terrain"]
  expected = gdc_jax.restore(grays["import.png"]) / 255.0
  assert terrain["modifier"] == "DISPLACE" and terrain["strength"] == 0.5
  assert terrain["image"] == "import_gdc.exr" and terrain["colorspace"] == "Non-Color"
  assert terrain["vertices"] == 33 * 25  # 32 quads along the longer side, 64x48 pixels
  np.testing.assert_allclose(terrain["x"], [-1.5, 1.5], atol=1e-5)  # size 3
  np.testing.assert_allclose(terrain["y"], [-1.125, 1.125], atol=1e-5)
  low, high = 0.5 * expected.min(), 0.5 * expected.max()
  assert low - 1e-4 <= terrain["z"][0] < terrain["z"][1] <= high + 1e-4, (terrain["z"], low, high)
  imported = results["imported.f32"]
  np.testing.assert_allclose(blender_pixels(work / "imported.f32", imported["size"]), expected,
                             rtol=0, atol=HEIGHT_ATOL)


BAD_INPUTS = {  # case: what its report says (a regular expression)
    "packed": r"'height\.png\.\d+' is packed into the \.blend: unpack it .*or turn on 'Copy "
              r"packed images'",
    "missing file": r"its file '.*no_such_height\.png' is missing",
    "no file": r"'Painted' has no file on disk .*Copy packed images",
    "float": r"'height_gdc\.exr' is a float image already .*nothing to do",
    "colour": r"gdc failed on 'colour\.png': .*colou?r image",
    "read-only folder": r"output folder '.*' is read-only",
    "linked material": r"node 'Height map' of 'Library source' is linked from a library: make "
                       r"it local first",
    "missing gdc": r"gdc not found at '.*no_such_gdc': set the gdc command's path in "
                   r"Preferences > Add-ons > GDC",
    "failing gdc": r"gdc failed on 'height\.png\.\d+': the model is out to lunch",
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_reported_in_blender_and_changes_nothing(session, case):
  _, results, stdout, _ = session
  outcome = results["cases"][case]
  message = outcome["error"] or _case_output(stdout, case)
  assert outcome["result"] == ["CANCELLED"], outcome
  assert re.search(BAD_INPUTS[case], message), message
  assert "Traceback" not in _case_output(stdout, case)
  assert outcome["unchanged"], (
      f"{case}: the node tree, modifiers or images changed: {outcome.get('difference')}")
  assert outcome["new_files"] == [], outcome["new_files"]  # e.g. no second_gdc.exr left


@pytest.mark.slow
def test_a_packed_image_restores_from_a_copy_when_asked(session):
  _, results, _, _ = session
  assert results["cases"]["packed copy"]["result"] == ["FINISHED"]
  assert results["packed"] == {"image": "height_gdc.exr", "still_packed": True}


@pytest.mark.slow
def test_the_operators_run_modal_in_blenders_window(tmp_path):
  """As clicked: modal, gdc polled on a timer (the UI stays live); one undo step; a screenshot
  for docs/usage/blender.md."""
  xvfb_run = shutil.which("xvfb-run")
  if BLENDER is None or xvfb_run is None:
    pytest.skip("needs blender and xvfb-run (apt-get install blender xvfb xauth)")
  hill = REPO.parent / "shared" / "data" / "heightmaps" / "terrain3d_hill1.npy"  # for the picture
  height = (np.round(np.clip(np.load(hill), 0, 1) * 255).astype(np.uint8) if hill.is_file()
            else terraced(256, 256, 40.0, seed=3))
  formats.write_png(tmp_path / "height.png", height)
  formats.write_png(tmp_path / "import.png", terraced(48, 64, 16.0, seed=1))
  blender.write_addon(tmp_path / "gdc_restore.zip", str(GDC))
  env = dict(os.environ, BLENDER_USER_CONFIG=str(tmp_path / "user" / "config"),
             BLENDER_USER_SCRIPTS=str(tmp_path / "user" / "scripts"))
  scene = tmp_path / "scene.blend"  # opening a .blend skips the splash screen
  subprocess.run([BLENDER, "-b", "--factory-startup", "--python-expr",
                  f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={str(scene)!r})"],
                 capture_output=True, check=True, timeout=300, env=env)
  proc = subprocess.run([xvfb_run, "-a", "-s", "-screen 0 1280x800x24", BLENDER,
                         "--factory-startup", "--enable-event-simulate", str(scene), "--python",
                         str(REPO / "tests" / "blender_ui_session.py"), "--", str(tmp_path)],
                        capture_output=True, text=True, timeout=600, env=env)
  assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
  results = json.loads((tmp_path / "ui_results.json").read_text())
  assert results["events"] == [["restore invoked", ["RUNNING_MODAL"]],
                               ["restore swapped", "height_gdc.exr"],
                               ["undone", "height.png"], ["redone", "height_gdc.exr"],
                               ["screenshot", True],
                               ["import executed", ["RUNNING_MODAL"]],
                               ["import done", "import_gdc.exr"]], results
  assert (tmp_path / "height_gdc.exr").is_file()  # beside the .blend
  screenshot = os.environ.get("GDC_BLENDER_SCREENSHOT")
  if screenshot:  # a palette keeps docs/usage/blender.md's picture small
    from PIL import Image  # pylint: disable=g-import-not-at-top

    with Image.open(tmp_path / "screenshot.png") as image:
      image.quantize(256, dither=Image.Dither.NONE).save(screenshot, optimize=True)
