"""gdc_jax.apps.app: the local web page, in a real (headless) Chromium, and its pieces.

The browser tests need the app extra (gradio), selenium and Debian's
chromium + chromium-driver (.ci/run installs them); they are skipped, with
the reason, where one is missing. One server and one browser serve the
whole module (a few seconds to start). GDC_APP_SCREENSHOTS=FOLDER also copies
the screenshots of a result there, page_1280x800.png and page_400.png (docs/).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import gdc_jax
from gdc_jax.apps import app
from gdc_jax.apps import app_flags
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.surfaces import relief as relief_lib
from gdc_jax.files import input_policy

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage")
WAIT_S = 60.0  # the first restore compiles the network
pytestmark = pytest.mark.filterwarnings("ignore::Warning:gradio.queueing")  # gradio's pandas use


def relief(size: int = 64) -> np.ndarray:
  """uint8 [size, size]: a low dome on a wavy ramp, a few dozen levels high (wide terraces)."""
  y, x = np.mgrid[0:size, 0:size] / (size - 1.0)
  height = (90.0 + 24.0 * np.exp(-((x - 0.6) ** 2 + (y - 0.4) ** 2) / 0.05) + 12.0 * x
            + 4.0 * np.sin(9.0 * y + 3.0 * x))
  return np.round(height).astype(np.uint8)


def free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


# ----------------------------------------------------------------------------
# Pieces without a server


def test_importing_gdc_jax_and_the_app_module_imports_no_gradio():
  code = "import sys, gdc_jax, gdc_jax.apps.app, gdc_jax.apps.cli; sys.exit('gradio' in sys.modules)"
  assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_bad_uploads_are_named_by_their_file_name(tmp_path):
  good = tmp_path / "good.png"
  formats.write_png(good, relief(32))
  truncated = tmp_path / "cut.png"
  truncated.write_bytes(good.read_bytes()[:200])
  rgb = tmp_path / "color.png"
  image = np.zeros((32, 32, 3), np.uint8)
  image[..., 0] = 200
  formats.write_png(rgb, image)
  text = tmp_path / "notes.png"
  text.write_text("not an image")
  cases = {truncated: "cut.png", rgb: "color image", text: "not a readable image"}
  for path, expected in cases.items():
    with pytest.raises(atomic.FormatError, match=expected) as caught:
      app.read_upload(path)
    assert str(tmp_path) not in str(caught.value)
  with pytest.raises(input_policy.InputError, match="good.png: image of 32x32 = 1024 pixels exceeds"):
    app.read_upload(good, max_pixels=1000)


def test_read_upload_describes_what_it_found(tmp_path):
  from PIL import Image  # pylint: disable=g-import-not-at-top

  path = tmp_path / "dome.png"
  formats.write_png(path, relief(48))
  upload = app.read_upload(path)
  assert (upload.gray.bits, upload.gray.jpeg, upload.format) == (8, False, "PNG")
  assert app.describe(upload) == "**dome.png**: 48×48 px, 8-bit PNG"
  assert app.slider_label(upload) == "Lit: 8-bit input | restored"
  ten_bit = tmp_path / "ten.png"
  levels = relief(48).astype(np.int64) * 4 + np.arange(48) % 4  # 10-bit levels
  formats.write_png(ten_bit, (levels * 64).astype(np.uint16))  # in a 16-bit file
  upload = app.read_upload(ten_bit)
  info = app.describe(upload)  # the file named once; the page's menu, not the CLI's --bits
  assert info.startswith("**ten.png**: 48×48 px, 10-bit PNG\n- 16-bit image holds 10-bit data")
  assert info.endswith('(choose "Bits of the input" to say otherwise)') and info.count("\n") == 1
  assert info.count("ten.png") == 1 and "--bits" not in info
  assert app.slider_label(upload) == "Lit: 10-bit input | restored"  # the bit-depth model
  restored = app.restore_upload(upload) * 257 / 64  # back in 10-bit levels
  assert np.abs(restored - levels).max() <= 0.5 + 1e-3
  twelve_bit = tmp_path / "twelve.png"
  levels = relief(48).astype(np.int64) * 16 + np.arange(48) % 16  # 12-bit levels
  formats.write_png(twelve_bit, (levels * 16).astype(np.uint16))
  upload = app.read_upload(twelve_bit)
  info = app.describe(upload)  # what was found, then what is done, each once
  assert info.startswith("**twelve.png**: 48×48 px, 12-bit PNG\n- 16-bit image holds 12-bit "
                         "data (all values multiples of 16)")
  assert info.endswith("\n- written through unchanged (12-bit data: the shipped models are "
                       "trained on steps of up to 10-bit data)")
  assert info.count("\n") == 2 and "restoring" not in info
  assert app.slider_label(upload) == "Lit: 12-bit input | written through"
  np.testing.assert_allclose(app.restore_upload(upload), levels * 16 / 257, atol=1e-4, rtol=0)
  sixteen_bit = tmp_path / "sixteen.png"
  values = relief(48).astype(np.uint16) * 257 + np.arange(48, dtype=np.uint16) % 7
  formats.write_png(sixteen_bit, values)
  info = app.describe(app.read_upload(sixteen_bit))
  assert info.startswith("**sixteen.png**: 48×48 px, 16-bit PNG\n- 16-bit image is already")
  assert info.count("\n") == 1 and info.count("through") == 1
  photo = tmp_path / "scan.jpg"
  Image.fromarray(relief(48)).save(photo, quality=90)
  upload = app.read_upload(photo)
  assert app.describe(upload) == "**scan.jpg**: 48×48 px, 8-bit JPEG"
  restored = app.restore_upload(upload)
  assert restored.shape == (48, 48) and restored.dtype == np.float32


def test_zoomed_crop_finds_the_window_that_differs():
  before = np.zeros((64, 80), np.uint8)
  after = before.copy()
  after[40:50, 10:20] = 200
  row, col, side = app.terrace_window(before, after, 16)
  assert side == 16 and row <= 40 and row + side >= 50 and col <= 10 and col + side >= 20
  crop = app.zoomed_crop(before, after, side=16, display=64)
  assert crop.shape == (64, 2 * 64 + 8)


def test_downloads_read_back_as_the_restored_heights(tmp_path):
  restored = relief(32).astype(np.float32) + np.linspace(-0.4, 0.4, 32, dtype=np.float32)
  files = app.write_heights(tmp_path, app.safe_stem("my map (1).png"), restored)
  assert sorted(p.name for p in tmp_path.iterdir()) == [
      "my_map_1_restored.exr", "my_map_1_restored.tif", "my_map_1_restored_16bit.png"]
  for kind, path in files.items():
    np.testing.assert_allclose(formats.read_height(path), restored,
                               atol=0.5 / 257 if kind == "png" else 1e-5, rtol=0)
  mesh = formats.read_mesh(app.write_stl(tmp_path / "relief.stl", restored, z_scale=0.5, base=2.0))
  mesh.merge_vertices()  # STL stores each triangle's corners apart
  assert mesh.is_watertight and np.isclose(mesh.bounds[1, 2], 2.0 + 0.5 * restored.max())
  with pytest.raises(app.PageError, match="base 0 leaves no solid"):
    app.write_stl(tmp_path / "flat.stl", restored - 200.0, base=0.0)


def test_page_handlers_relight_and_remesh_without_restoring(tmp_path):
  pytest.importorskip("gradio")
  path = tmp_path / "dome.png"
  formats.write_png(path, relief(32))
  demo = app.build_app(tmp_path)
  fns = {f.fn.__name__: f.fn for f in demo.fns.values()}
  info, status, pair, crop, *downloads, state = fns["on_restore"](
      str(path), "auto", "auto", False, 135.0, 25.0, 1.0, None, progress=lambda *a, **k: None)
  assert "32×32 px" in info and status.endswith(app.WRITING) and downloads == [None] * 4
  assert pair["label"] == "Lit: 8-bit input | restored"
  exr, png, tif, stl, status = fns["on_files"](state, 1.0, 10.0, None, status)
  assert status.endswith(" s. Files ready.") and "  " not in status and all(Path(p).is_file() for p in (exr, png, tif, stl))
  assert Path(state["folder"]).parent == tmp_path
  relit, _ = fns["on_light"](state, 45.0, 60.0, 3.0)
  assert np.array_equal(relit[1], app.lit(state["restored"], azimuth_deg=45.0, elevation_deg=60.0,
                                          exaggeration=3.0))
  stl, status = fns["on_mesh"](state, 1.0, -500.0, None, status)
  assert stl is None and status.endswith(' s. **STL:** "Base thickness" -500 must be >= 0')
  _, error, *rest = fns["on_restore"](str(tmp_path / "missing.png"), "auto", "auto", False,
                                      135.0, 25.0, 1.0, state, progress=lambda *a, **k: None)
  assert error.startswith("**Error:**") and rest == [None] * 7
  assert not Path(state["folder"]).exists()  # the previous result goes with the next upload


def test_a_new_restore_and_a_clear_first_reset_the_page(tmp_path):
  gr = pytest.importorskip("gradio")
  path = tmp_path / "dome.png"
  formats.write_png(path, relief(32))
  demo = app.build_app(tmp_path)
  fns = {f.fn.__name__: f.fn for f in demo.fns.values()}
  *_, state = fns["on_restore"](str(path), "auto", "auto", False, 135.0, 25.0, 1.0, None,
                                progress=lambda *a, **k: None)
  info, status, slider, crop, *downloads, cleared = fns["on_reset"](state)
  assert (info, status, crop, cleared) == ("", "", None, None)  # an old error goes too
  assert slider == gr.update(value=None, label="Lit: input | restored")
  assert all(d == gr.update(value=None, interactive=False) for d in downloads)
  assert not Path(state["folder"]).exists()
  assert fns["on_ready"]({"path": "x.exr"}, None) == (gr.update(interactive=True),
                                                      gr.update(interactive=False))
  (upload,) = [b for b in demo.blocks.values() if isinstance(b, gr.File)]
  (run,) = [b for b in demo.blocks.values() if isinstance(b, gr.Button)
            and not isinstance(b, gr.DownloadButton)]
  first = {}  # what an upload, a clear and a rerun run first: the reset, of every output
  for dep in demo.fns.values():
    for block, event in dep.targets:
      if block in (upload._id, run._id):
        first[event] = (dep.fn.__name__, len(dep.outputs))
  assert first == {"upload": ("on_reset", 9), "clear": ("on_reset", 9),
                   "click": ("on_reset", 9)}


def _files(folder: Path) -> dict[str, int]:
  """Every file under folder → its size (what a request must leave as it was)."""
  return {str(p.relative_to(folder)): p.stat().st_size for p in folder.rglob("*") if p.is_file()}


def test_page_refusals_are_one_line_on_the_page_and_the_console(tmp_path, capfd):
  gr = pytest.importorskip("gradio")
  root = tmp_path / "app"
  (root / "upload").mkdir(parents=True)
  good = root / "upload" / "dome.png"
  formats.write_png(good, relief(32))
  notes = root / "upload" / "notes.txt"
  notes.write_text("not an image")
  fns = {f.fn.__name__: f.fn for f in app.build_app(root).fns.values()}
  payload = {"path": str(good), "orig_name": "dome.png"}  # as the browser sends an upload
  settings = dict(model="auto", bits="auto", ensemble=False, azimuth=135.0, elevation=25.0,
                  exaggeration=1.0)
  cases = [
      (dict(path={"path": str(notes), "orig_name": "notes.txt"}),
       "notes.txt: unsupported input format '.txt'; use one of .png"),
      (dict(path={"path": 7}), "the upload is not a file (got int)"),
      (dict(bits="99"), '"Bits of the input" is one of auto, 1, 2,'),
      (dict(model="nosuch"), '"Model" is one of auto, '),
      (dict(ensemble="yes"), '"Self-ensemble" is on or off (true or false), not \'yes\''),
      (dict(azimuth=999), '"Light azimuth" 999 must lie in 0..360'),
      (dict(exaggeration="abc"), '"Height exaggeration" must be a number, not \'abc\''),
      (dict(elevation=float("nan")), '"Light elevation" nan is not a finite number'),
  ]
  before = _files(root)
  capfd.readouterr()
  for change, message in cases:
    call = dict(dict(path=payload, **settings), **change)
    _, status, *rest = fns["on_restore"](*call.values(), None, progress=lambda *a, **k: None)
    assert status.startswith(f"**Error:** {message}") and rest == [None] * 7, (change, status)
    err = capfd.readouterr().err
    assert err.startswith(f"gdc app: refused: {message}") and err.count("\n") == 1, err
    assert _files(root) == before  # nothing written, no temporary left
  *_, state = fns["on_restore"](payload, *settings.values(), None, progress=lambda *a, **k: None)
  before = _files(root)
  capfd.readouterr()
  for z_scale, base, max_error, message in [("abc", 10.0, None, '"z-scale" must be a number'),
                                            (1.0, 10.0, -1, '"Max error" -1 must be >= 0'),
                                            (1.0, True, None, '"Base thickness" must be a number')]:
    stl, status = fns["on_mesh"](state, z_scale, base, max_error, "Restored in 1.0 s.")
    assert stl is None and status.startswith(f"Restored in 1.0 s. **STL:** {message}")
    err = capfd.readouterr().err
    assert err.startswith(f"gdc app: refused: {message}") and err.count("\n") == 1, err
  assert fns["on_light"](state, 135.0, 0.0, 1.0) == (gr.skip(), gr.skip())  # pictures stay
  assert capfd.readouterr().err == (
      'gdc app: refused: "Light elevation" 0 must lie in 1..90\n')
  assert _files(root) == before


def test_mesh_budget_refuses_before_writing_and_names_the_max_error_that_fits(tmp_path,
                                                                             monkeypatch):
  rng = np.random.default_rng(0)
  noise = rng.uniform(0, 255, (48, 48)).astype(np.float32)  # full grid: 2·47² + 3·188 faces
  path = tmp_path / "relief.stl"
  with pytest.raises(app.PageError) as refused:
    app.write_stl(path, noise, max_triangles=1500)
  message = str(refused.value)
  assert message.startswith("the relief would have about 4,") and "over the page's limit of " \
      "1,500 triangles; a Max error of " in message and "\n" not in message
  assert list(tmp_path.iterdir()) == []
  fits = float(message.split("a Max error of ")[1].split()[0])
  assert fits > 1.0
  app.write_stl(path, noise, max_error=fits, max_triangles=1500)
  assert 2 < len(formats.read_mesh(path).faces) <= 1500
  monkeypatch.setattr(relief_lib, "faces_estimate", lambda *a: 0)  # an estimate that was low
  before = path.read_bytes()
  with pytest.raises(app.PageError, match=r"the relief has 4,\d{3} triangles .* over the page's"):
    app.write_stl(path, noise, max_triangles=1500)
  assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]


def test_relief_faces_estimate_is_exact_on_small_maps_and_close_on_large_ones():
  from gdc_jax.surfaces import relief as relief_lib  # pylint: disable=g-import-not-at-top

  rng = np.random.default_rng(1)
  small = relief(40).astype(np.float32)
  for max_error in (0.0, 0.3):
    assert relief_lib.faces_estimate(small, max_error) == len(
        relief_lib.relief_solid(small, max_error=max_error)[1])
  y, x = np.mgrid[0:520, 0:640] / 100.0  # 333 k pixels: the estimate samples 16 crops of 128²
  large = (100 + 30 * np.sin(x) * np.cos(1.3 * y) + 10 * np.sin(5 * x + y)
           + rng.normal(0, 0.3, x.shape)).astype(np.float32)
  actual = len(relief_lib.relief_solid(large, max_error=0.5)[1])
  assert 0.8 * actual <= relief_lib.faces_estimate(large, 0.5) <= 1.25 * actual


def test_a_result_goes_with_its_session_state(tmp_path):
  gr = pytest.importorskip("gradio")
  demo = app.build_app(tmp_path)
  (state,) = [b for b in demo.blocks.values() if isinstance(b, gr.State)]
  assert state.time_to_live == app.RESULT_TTL_S
  folder = tmp_path / "result-x"
  folder.mkdir()
  (folder / "map.stl").write_bytes(b"solid")
  outside = tmp_path.parent / f"{tmp_path.name}-outside"
  outside.mkdir()
  state.delete_callback({"folder": str(outside)})  # never a folder outside the app's
  state.delete_callback({"folder": str(folder)})  # what Gradio calls when the state expires
  assert outside.exists() and not folder.exists()
  state.delete_callback(None)


def test_command_line_defaults_bind_loopback():
  import argparse  # pylint: disable=g-import-not-at-top

  parser = argparse.ArgumentParser()
  app.add_arguments(parser)
  args = parser.parse_args([])
  assert (args.host, args.port) == ("127.0.0.1", app.DEFAULT_PORT)
  assert parser.parse_args(["--host", "0.0.0.0"]).host == "0.0.0.0"
  with pytest.raises(app.PageError, match="--port 0 is not a port"):
    app.main(parser.parse_args(["--port", "0"]))


def test_serve_says_it_starts_before_the_warm_up(monkeypatch, capsys):
  def start(*args, **kwargs):  # the warm-up and the server: seconds, after the first line
    assert capsys.readouterr().out == "gdc app: starting, warming up the model…\n"
    raise KeyboardInterrupt

  monkeypatch.setattr(app, "start", start)
  with pytest.raises(KeyboardInterrupt):
    app.serve("127.0.0.1", free_port())


# ----------------------------------------------------------------------------
# The served page


@pytest.fixture(scope="module")
def server():
  pytest.importorskip("gradio")
  started = app.start("127.0.0.1", free_port(), max_upload_mb=1, warm_up=False)
  yield started
  started.close()
  assert not started.root.exists()


@pytest.fixture(scope="module")
def browser(server, tmp_path_factory):
  webdriver = pytest.importorskip("selenium.webdriver")
  if not (CHROMIUM and CHROMEDRIVER):
    pytest.skip("needs Debian's chromium and chromium-driver (apt-get install chromium "
                "chromium-driver; .ci/run does)")
  options = webdriver.ChromeOptions()
  options.binary_location = CHROMIUM
  for flag in CHROMIUM_FLAGS + ("--window-size=1280,800",
                                f"--user-data-dir={tmp_path_factory.mktemp('chromium')}"):
    options.add_argument(flag)
  driver = webdriver.Chrome(service=webdriver.ChromeService(executable_path=CHROMEDRIVER),
                            options=options)
  driver.downloads = tmp_path_factory.mktemp("downloads")
  driver.execute_cdp_cmd("Browser.setDownloadBehavior",
                         {"behavior": "allow", "downloadPath": str(driver.downloads)})
  yield driver
  driver.quit()


def _wait(predicate, what: str, timeout_s: float = WAIT_S):
  deadline = time.monotonic() + timeout_s
  while time.monotonic() < deadline:
    value = predicate()
    if value:
      return value
    time.sleep(0.1)
  raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def _text(driver, elem_id: str) -> str:
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  return driver.find_element(By.ID, elem_id).text


def _upload(driver, url: str, path: Path) -> None:
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  driver.get(url)
  field = _wait(lambda: driver.find_elements(By.CSS_SELECTOR, f"#{app.ELEM['upload']} "
                                             "input[type=file]"), "the upload field")
  field[0].send_keys(str(path))


def _button(driver, name: str):
  """The download button `name` ('exr', 'png', ...) of the page."""
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  elem_id = app.ELEM[name]
  return driver.find_element(By.CSS_SELECTOR, f"#{elem_id} button, button#{elem_id}")


DOWNLOADS = ("exr", "png", "tif", "stl")


@pytest.mark.slow
def test_page_restores_an_upload_and_downloads_the_exact_exr(server, browser, tmp_path):
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  gray = relief(128)
  path = tmp_path / "dome.png"
  formats.write_png(path, gray)
  _upload(browser, server.url, path)
  _wait(lambda: "Files ready" in _text(browser, app.ELEM["status"]), "the restored result")
  assert _text(browser, app.ELEM["info"]) == "dome.png: 128×128 px, 8-bit PNG"
  assert browser.find_elements(By.CSS_SELECTOR, f"#{app.ELEM['slider']} img")

  _button(browser, "exr").click()
  exr = _wait(lambda: [p for p in browser.downloads.glob("*.exr")], "the EXR download", 20.0)[0]
  np.testing.assert_allclose(formats.read_height(exr), gdc_jax.restore(gray), atol=1e-5, rtol=0)


@pytest.fixture
def command_line_page():
  """`python -m gdc_jax.apps.app` (the page as `gdc app` serves it, shipped limits), its URL."""
  pytest.importorskip("gradio")
  url = f"http://127.0.0.1:{free_port()}/"
  page = subprocess.Popen([sys.executable, "-m", "gdc_jax.apps.app", "--no-warm-up", "--port",
                           url.rsplit(":", 1)[1].strip("/")], stdout=subprocess.PIPE, text=True)
  stuck = threading.Timer(WAIT_S, page.kill)  # a page that never starts ends the reads below
  stuck.start()
  try:
    lines = [page.stdout.readline(), page.stdout.readline()]  # the first at once, then the URL
    stuck.cancel()
    assert lines == ["gdc app: starting…\n", f"gdc app: serving on {url} (Ctrl-C to stop)\n"]
    yield url
  finally:
    stuck.cancel()
    page.terminate()
    page.wait(timeout=30)


@pytest.mark.slow
def test_page_of_a_result_fits_a_laptop_and_a_phone(command_line_page, browser, tmp_path):
  """Writes the screenshots (GDC_APP_SCREENSHOTS=docs: docs/page_1280x800.png, page_400.png)."""
  from selenium.webdriver.common import action_chains  # pylint: disable=g-import-not-at-top
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  path = tmp_path / "dome.png"
  formats.write_png(path, relief(256))
  _upload(browser, command_line_page, path)
  _wait(lambda: "Files ready" in _text(browser, app.ELEM["status"]), "the restored result")
  # The downloads show with the result, above the fold of a 1280×800 screen (less about 100 px
  # of the browser's bars; this window's page is 1280×657).
  bottom = browser.execute_script(f"return document.getElementById('{app.ELEM['stl']}')"
                                  ".getBoundingClientRect().bottom")
  assert browser.execute_script("return window.innerWidth") == 1280 and bottom <= 700, bottom

  browser.execute_script("document.activeElement.blur()")  # no button shown hovered or focused
  action_chains.ActionChains(browser).move_to_element(
      browser.find_element(By.TAG_NAME, "h2")).perform()
  shots = {}  # a laptop's screen; a phone's width, the whole page
  for width, name in ((1280, "page_1280x800.png"), (400, "page_400.png")):
    metrics = {"width": width, "height": 800, "deviceScaleFactor": 1, "mobile": width < 600}
    browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", metrics)
    time.sleep(0.5)
    assert browser.execute_script("return document.documentElement.scrollWidth") <= width
    if width < 600:
      metrics["height"] = browser.execute_script("return document.documentElement.scrollHeight")
      browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", metrics)
      time.sleep(0.5)
    browser.execute_script("window.scrollTo(0, 0)")
    shots[name] = tmp_path / name
    assert browser.save_screenshot(str(shots[name]))
    assert shots[name].stat().st_size > 10_000
  browser.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})
  folder = os.environ.get("GDC_APP_SCREENSHOTS")
  if folder:
    for name, shot in shots.items():
      shutil.copyfile(shot, Path(folder) / name)


@pytest.mark.slow
def test_downloads_wait_for_a_result_and_a_clear_clears_it(server, browser, tmp_path):
  from selenium.webdriver.common.by import By  # pylint: disable=g-import-not-at-top

  browser.get(server.url)
  _wait(lambda: browser.find_elements(By.ID, app.ELEM["exr"]), "the page")
  assert [_button(browser, name).is_enabled() for name in DOWNLOADS] == [False] * 4
  path = tmp_path / "ten.png"
  levels = relief(64).astype(np.int64) * 4 + np.arange(64) % 4  # 10-bit levels
  formats.write_png(path, (levels * 64).astype(np.uint16))
  _upload(browser, server.url, path)
  _wait(lambda: "Files ready" in _text(browser, app.ELEM["status"]), "the restored result")
  assert _text(browser, app.ELEM["slider"]).startswith("Lit: 10-bit input | restored")
  assert _text(browser, app.ELEM["info"]).startswith("ten.png: 64×64 px, 10-bit PNG\n")
  assert [_button(browser, name).is_enabled() for name in DOWNLOADS] == [True] * 4
  (folder,) = [p for p in server.root.glob("result-*") if (p / "ten_relief.stl").exists()]

  browser.find_element(By.CSS_SELECTOR, f"#{app.ELEM['upload']} button[aria-label=Clear]").click()
  _wait(lambda: not any(_button(browser, name).is_enabled() for name in DOWNLOADS),
        "the downloads disabled", 10.0)
  assert (_text(browser, app.ELEM["info"]), _text(browser, app.ELEM["status"])) == ("", "")
  assert _text(browser, app.ELEM["slider"]).startswith("Lit: input | restored")
  for name in ("slider", "crop"):
    assert not browser.find_elements(By.CSS_SELECTOR, f"#{app.ELEM[name]} img"), name
  assert not folder.exists()  # the result's files went with it


@pytest.mark.slow
def test_truncated_png_gives_a_message_and_the_server_goes_on(server, browser, tmp_path):
  good = tmp_path / "whole.png"
  formats.write_png(good, relief(64))
  cut = tmp_path / "cut.png"
  cut.write_bytes(good.read_bytes()[:300])
  _upload(browser, server.url, cut)
  message = _wait(lambda: "Error" in _text(browser, app.ELEM["status"])
                  and _text(browser, app.ELEM["status"]), "the error message")
  assert "cut.png" in message and server.root.as_posix() not in message
  with urllib.request.urlopen(server.url, timeout=10) as response:
    assert response.status == 200
  _upload(browser, server.url, good)
  _wait(lambda: "Restored" in _text(browser, app.ELEM["status"]), "a restore after the error")


def test_server_binds_loopback_only(server):
  assert server.demo.server_name == "127.0.0.1"
  port = server.demo.server_port
  others = {info[4][0] for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
  others -= {"127.0.0.1"}
  others = {a for a in others if not a.startswith("127.")}
  for address in others:
    with socket.socket() as s:
      s.settimeout(2)
      assert s.connect_ex((address, port)) != 0, f"answers on {address}:{port}"


def test_uploads_above_the_size_limit_are_refused(server):
  boundary = "gdcboundary"
  body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"files\"; "
          f"filename=\"big.png\"\r\nContent-Type: image/png\r\n\r\n").encode()
  body += b"\0" * (1_200_000) + f"\r\n--{boundary}--\r\n".encode()
  request = urllib.request.Request(f"{server.url}gradio_api/upload", data=body, method="POST",
                                   headers={"Content-Type":
                                            f"multipart/form-data; boundary={boundary}"})
  with pytest.raises(urllib.error.HTTPError) as refused:
    urllib.request.urlopen(request, timeout=20)
  assert refused.value.code == 413
  assert not list(server.root.rglob("big.png"))


def test_served_refusals_print_one_line_and_uploads_leave_no_temporary(server, tmp_path, capfd):
  client_lib = pytest.importorskip("gradio_client")
  rgb = tmp_path / "color.png"
  image = np.zeros((16, 16, 3), np.uint8)
  image[..., 0] = 200
  formats.write_png(rgb, image)
  notes = tmp_path / "notes.txt"
  notes.write_text("not an image")
  gray = tmp_path / "gray.png"
  formats.write_png(gray, relief(16))
  client = client_lib.Client(server.url, verbose=False)
  before = set(_files(server.root))
  capfd.readouterr()
  cases = [(rgb, "auto", "color.png: color image"), (notes, "auto", "notes.txt: unsupported"),
           (gray, "99", '"Bits of the input" is one of')]
  for path, bits, message in cases:
    result = client.predict(client_lib.handle_file(str(path)), "auto", bits, False, 135.0, 25.0,
                            1.0, api_name="/on_restore")
    assert result[1].startswith(f"**Error:** {message}"), result[1]
  out = capfd.readouterr()
  assert "Traceback" not in out.err + out.out
  assert out.err.count("gdc app: refused: ") == len(cases)
  added = set(_files(server.root)) - before  # only the uploads themselves, each in its folder
  assert sorted(Path(name).name for name in added) == sorted(p.name for p, _, _ in cases), added


@pytest.mark.parametrize("path", ["/etc/passwd", str(Path(__file__).resolve())])
def test_files_are_served_only_from_the_app_folder(server, path):
  with pytest.raises(urllib.error.HTTPError) as refused:
    urllib.request.urlopen(f"{server.url}gradio_api/file={path}", timeout=10)
  assert refused.value.code in (403, 404)


def test_gdc_app_is_a_subcommand_of_the_cli():
  from gdc_jax.apps import cli  # pylint: disable=g-import-not-at-top
  from gdc_jax.apps import main  # pylint: disable=g-import-not-at-top

  args = cli.build_parser([main.APP_COMMAND]).parse_args(["app", "--port", "7999"])
  assert args.func is main._run_app and args.port == 7999 and args.host == "127.0.0.1"
  assert app.add_arguments is app_flags.add_arguments and app.DEFAULT_PORT == 7860


@pytest.mark.slow
def test_a_page_request_stays_within_its_memory_and_mesh_budget():
  from benchmarks import page  # pylint: disable=g-import-not-at-top

  (row,) = page.run(["noise"], side=384, max_triangles=100_000)  # full grid: 294 k triangles
  assert row["peak_rss_mb"] < page.RSS_BOUND_MB
  assert "over the page's limit of 100,000 triangles; a Max error of" in row["files"]
  assert row["mesh"].endswith("Files ready.") and 2 < row["stl_triangles"] <= 100_000
  assert row["stl_mb"] <= (84 + 50 * 100_000) / 1e6 and row["leftovers"] == []
