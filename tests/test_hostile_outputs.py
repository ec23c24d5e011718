"""Issue 25, sections 2 and 3: nothing non-finite or out of bound is written.

Each case runs the command in-process (cli.main), checks the one-line error
and the exit status, and compares the folder's files before and after
(nothing written, no temporary left). RuntimeWarnings are errors here: every
refusal comes before numpy would overflow.
"""

import json
import shutil
import types
from pathlib import Path

import jax
import numpy as np
import pytest
from PIL import Image

import gdc_jax
from gdc_jax.apps import app
from gdc_jax.apps import cli
from gdc_jax.core import models
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.restoration import checkpoint
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import pipeline
from gdc_jax.restoration import registry
from gdc_jax.surfaces import relief
from gdc_jax.surfaces import shading

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning", "error::numpy.exceptions.ComplexWarning")

TINY = models.ModelConfig(width=8, depth=2)


def _relief(shape=(32, 48)) -> np.ndarray:
  y, x = np.mgrid[:shape[0], :shape[1]]
  h = 100 + 40 * np.exp(-((x - shape[1] / 2) ** 2 + (y - shape[0] / 2) ** 2) / 120.0) + 4 * np.sin(x / 4)
  return np.round(h).astype(np.uint8)


@pytest.fixture(scope="module")
def tiny_params():
  return models.init_params(models.make_model(TINY), jax.random.key(0), patch=8)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, tiny_params):
  return checkpoint.save_model(tmp_path_factory.mktemp("model") / "tiny", tiny_params, TINY)


@pytest.fixture
def work(tmp_path):
  """A folder with a.png (8-bit), a.exr (the same heights), quad.obj (with UVs)."""
  gray = _relief()
  Image.fromarray(gray).save(tmp_path / "a.png")
  formats.write_height(tmp_path / "a.exr", gray.astype(np.float32), units="levels")
  (tmp_path / "quad.obj").write_text(_QUAD.format(u="0"))
  return tmp_path


_QUAD = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt {u} 1\n"
         "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")


def _files(folder: Path) -> dict[str, bytes]:
  """Every file under `folder` (hidden ones too) → its bytes."""
  return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
          if p.is_file()}


def _refused(capsys, folder: Path, argv, *expected: str) -> str:
  """Runs `gdc argv`; asserts exit 1, one `gdc: error:` line holding `expected` (besides
  `gdc: warning:` lines, no other output), and `folder`'s files unchanged. Returns the line."""
  before = _files(folder)
  capsys.readouterr()
  assert cli.main([str(a) for a in argv]) == 1
  err = capsys.readouterr().err
  lines = [line for line in err.strip().splitlines() if not line.startswith("gdc: warning: ")]
  assert len(lines) == 1 and lines[0].startswith("gdc: error: "), err
  for text in expected:
    assert text in lines[0], lines[0]
  assert _files(folder) == before
  return lines[0]


# ----------------------------------------------------------------------------
# Section 2: restored heights


def test_refine_weight_beyond_float32_is_refused_before_any_write(work, model_dir, capsys):
  _refused(capsys, work, ["restore", work / "a.png", "-o", work / "g.exr", "--checkpoint",
                          model_dir, "-q", "--refine", "1e39"],
           "a.png: refine 1e+39", f"at most {pipeline.MAX_REFINE_WEIGHT:g}")


def test_refine_1e308_on_4bit_data_is_refused(work, model_dir, capsys):
  levels = np.arange(32 * 48).reshape(32, 48) // 100 % 16  # 4-bit levels in a 16-bit PNG
  Image.fromarray((levels * 4369).astype(np.uint16)).save(work / "four.png")
  _refused(capsys, work, ["restore", work / "four.png", "-o", work / "g.png", "--checkpoint",
                          model_dir, "-q", "--refine", "1e308"], "refine 1e+308")


def test_api_refine_inf_raises_naming_refine(model_dir):
  with pytest.raises(pipeline.RestoreError, match=r"refine inf: the refinement weight must be"):
    gdc_jax.restore(_relief(), model=model_dir, refine=float("inf"))
  restored = gdc_jax.restore(_relief(), model=model_dir, refine=pipeline.MAX_REFINE_WEIGHT)
  assert np.all(np.isfinite(restored)) and np.array_equal(np.round(restored), _relief())


def test_finite_weights_that_overflow_give_an_error_naming_the_model(work, tiny_params, capsys):
  huge = jax.tree_util.tree_map(lambda x: x * 1e30, tiny_params)
  assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(huge))  # passes the load
  folder = checkpoint.save_model(work / "huge", huge, TINY)
  line = _refused(capsys, work, ["restore", work / "a.png", "-o", work / "g.exr",
                                 "--checkpoint", folder, "-q"],
                  f"model {folder}: its output holds", "NaN or Inf heights")
  assert "Traceback" not in line
  with pytest.raises(pipeline.RestoreError, match="NaN or Inf heights"):
    gdc_jax.restore(_relief(), model=folder)


@pytest.mark.parametrize("field,value,expected", [
    ("input_scale", 1e38, "field model.input_scale must be nonzero and at most 1000 in size"),
    ("input_scale", 0.0, "field model.input_scale must be nonzero"),
    ("input_offset", 1e30, "field model.input_offset must be at most 1e+06 gray levels"),
    ("residual_bound", 1e9, "field model.residual_bound must be in (0, 128] gray levels"),
])
def test_model_json_fields_out_of_range_are_refused_on_load(work, model_dir, capsys, field, value,
                                                            expected):
  folder = work / "edited"
  shutil.copytree(model_dir, folder)
  record = json.loads((folder / model_folder.MODEL_JSON).read_text())
  record["model"][field] = value
  (folder / model_folder.MODEL_JSON).write_text(json.dumps(record))
  with pytest.raises(model_folder.CheckpointError, match=expected.replace("(", r"\(")
                     .replace(")", r"\)").replace("+", r"\+")):
    checkpoint.load_model_config(folder)
  _refused(capsys, work, ["restore", work / "a.png", "-o", work / "g.exr", "--checkpoint",
                          folder, "-q"], f"{folder / model_folder.MODEL_JSON}: {expected}")


def test_the_shipped_bounds_load():  # 0.5 for rounding, 8 for JPEG: inside the ranges
  for name in ("default", "jpeg", "bitdepth"):
    config, _ = checkpoint.load_model_config(registry.model_dir(name))
    assert 0 < config.residual_bound <= checkpoint.MAX_RESIDUAL_BOUND


def test_check_restored_refuses_non_finite_and_out_of_bound_heights():
  images = np.zeros((1, 8, 8), np.float32)
  record = pipeline.Record("tiny", 8)
  pipeline.check_restored(images + 0.499, images, TINY, record)  # inside the clip
  with pytest.raises(pipeline.RestoreError, match=r"model tiny: its output is 0.6 levels from "
                     r"the input, beyond the model's residual bound 0.5"):
    pipeline.check_restored(images + np.float32(0.6), images, TINY, record)
  nan = images.copy()
  nan[0, 2, 3] = np.nan
  with pytest.raises(pipeline.RestoreError, match="model tiny: its output holds 1 NaN or Inf"):
    pipeline.check_restored(nan, images, TINY, record)
  refined = record._replace(refine_weight=0.1)
  with pytest.raises(pipeline.RestoreError, match="model tiny with refine 0.1: its output holds"):
    pipeline.check_restored(nan, images, TINY, refined)
  # After the JPEG projection: within 8·c (nonexpansive per 8x8 block); unbounded: finite only.
  projected = record._replace(jpeg_projected=True)
  pipeline.check_restored(images + 3.9, images, TINY, projected)
  with pytest.raises(pipeline.RestoreError, match="residual bound 4"):
    pipeline.check_restored(images + 4.1, images, TINY, projected)
  pipeline.check_restored(images + 50.0, images, models.ModelConfig(width=8, depth=2,
                                                                    bounded=False), record)


# ----------------------------------------------------------------------------
# Section 3: meshes, displacements, shading


@pytest.mark.parametrize("flags,expected", [
    (["--base", "1e308"], "a.exr: --base 1e+308 puts the top of the solid at z = 1e+308, "
                          "beyond float32's largest 3.403e+38"),
    (["--pixel-size", "1e300"], "a.exr: --pixel-size 1e+300 puts the 48x32 pixels' vertices "
                                "up to 4.7e+301, beyond float32"),
    (["--z-scale", "1e200", "--base", "1e200"], "a.exr: --z-scale 1e+200 lifts heights of up "
                                                "to 140 levels to 1.4e+202, beyond float32"),
    (["--z-scale", "1e38", "--surface-only"], "--z-scale 1e+38 lifts heights"),
    (["--pixel-size", "1e-300"], "m.stl: --pixel-size 1e-300 is too small: 1570 of the 1570 faces would have zero area"),
    (["--pixel-size", "1e-300", "--surface-only"], "faces would have zero area in float32"),
])
def test_mesh_beyond_float32_is_refused_naming_the_flag(work, capsys, flags, expected):
  _refused(capsys, work, ["mesh", work / "a.exr", "-o", work / "m.stl"] + flags, expected)


def test_restore_with_a_mesh_beyond_float32_writes_neither_file(work, model_dir, capsys):
  _refused(capsys, work, ["restore", work / "a.png", "-o", work / "g.exr", "--checkpoint",
                          model_dir, "-q", "--mesh", work / "r.stl", "--base", "1e39"],
           "a.png: --base 1e+39 puts the top of the solid at z = 1e+39")


def test_restore_preview_too_steep_to_shade_writes_nothing(work, model_dir, capsys):
  _refused(capsys, work, ["restore", work / "a.png", "-o", work / "g.exr", "--checkpoint",
                          model_dir, "-q", "--preview", work / "p.png", "--shade-z-scale", "1e30"],
           "p.png: --shade-z-scale 1e+30 makes slopes of up to")


def test_displace_beyond_float32_and_nan_uvs_are_refused(work, capsys):
  _refused(capsys, work, ["displace", work / "quad.obj", work / "a.exr", "-o", work / "d.obj",
                          "--amount", "1e308"],
           "quad.obj: --amount 1e+308 moves vertices by up to 5.4902e+307", "beyond float32")
  (work / "nan.obj").write_text(_QUAD.format(u="nan"))
  _refused(capsys, work, ["displace", work / "nan.obj", work / "a.exr", "-o", work / "d.obj"],
           "nan.obj: the UV (texture) coordinates of 1 of the 4 vertices are NaN or Inf "
           "(the first: vertex 3)")
  assert cli.main(["displace", str(work / "quad.obj"), str(work / "a.exr"), "-o",
                   str(work / "d.obj"), "--amount", "1e30"]) == 0  # large, but float32 holds it
  assert np.all(np.isfinite(formats.read_mesh(work / "d.obj").vertices.astype(np.float32)))


def test_shade_refuses_overflowing_z_scale_all_nan_and_complex_maps(work, capsys):
  for z_scale, expected in (("1e39", "--shade-z-scale 1e+39 is not a number within float32"),
                            ("1e20", "--shade-z-scale 1e+20 makes slopes of up to")):
    _refused(capsys, work, ["shade", work / "a.exr", "-o", work / "s.png", "--shade-z-scale",
                            z_scale], f"a.exr: {expected}")
  np.save(work / "nan.npy", np.full((32, 32), np.nan, np.float32))
  _refused(capsys, work, ["shade", work / "nan.npy", "-o", work / "s.png"],
           "nan.npy: height map holds only NaN or Inf values; nothing to shade")
  np.save(work / "complex.npy", _relief().astype(np.complex64) + 1j)
  _refused(capsys, work, ["shade", work / "complex.npy", "-o", work / "s.png"],
           "complex.npy: holds complex", "values, not real heights")
  lonely = np.full((32, 32), np.nan, np.float32)
  lonely[::2, ::2] = 100.0  # valid pixels, but no face of three
  np.save(work / "lonely.npy", lonely)
  _refused(capsys, work, ["shade", work / "lonely.npy", "-o", work / "s.png"],
           "lonely.npy: no pixel is valid with its right and lower neighbours")


def test_page_mesh_beyond_float32_is_an_error_and_no_stl(tmp_path):
  restored = _relief().astype(np.float32)
  with pytest.raises(app.PageError, match=r"^base 1e\+308 puts the top of the solid"):
    app.write_stl(tmp_path / "r.stl", restored, base=1e308)
  with pytest.raises(app.PageError, match=r"^z-scale 1e\+300 lifts heights"):
    app.write_stl(tmp_path / "r.stl", restored, z_scale=1e300)
  assert list(tmp_path.iterdir()) == []
  pytest.importorskip("gradio")
  fns = {f.fn.__name__: f.fn for f in app.build_app(tmp_path).fns.values()}
  folder = tmp_path / "result"
  folder.mkdir()
  state = dict(upload=types.SimpleNamespace(name="dome.png"), restored=restored,
               folder=str(folder))
  stl, status = fns["on_mesh"](state, 1.0, 1e308, None, "Restored in 1.0 s.")
  assert stl is None and "**STL:** base 1e+308 puts the top of the solid" in status
  assert "Files ready" not in status and list(folder.iterdir()) == []


# ----------------------------------------------------------------------------
# The library checks behind them


def test_relief_errors_name_the_parameter():
  h = np.full((4, 5), 10.0)
  for kwargs, parameter in ((dict(base=1e308), "base"), (dict(pixel_size=1e300), "pixel_size"),
                            (dict(z_scale=1e40), "z_scale"), (dict(pixel_size=1e-300), "pixel_size"),
                            (dict(z_scale=0.0), "z_scale"), (dict(base=float("nan")), "base")):
    with pytest.raises(relief.ReliefError) as caught:
      relief.relief_solid(h, **kwargs)
    assert caught.value.parameter == parameter and str(caught.value).startswith(parameter)
  # z = 1e-50 at the border is 0 in float32: walls of zero area, the base is to blame.
  with pytest.raises(relief.ReliefError, match="base 1e-50 is too thin at the lowest border point"):
    relief.relief_solid(np.zeros((3, 3)), base=1e-50)
  vertices, faces = relief.relief_solid(h, pixel_size=1e-15, base=1e30)  # small, large: holds
  assert not relief.zero_area_faces(vertices, faces).any()


def test_displace_errors_name_the_parameter():
  vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
  faces = np.array([[0, 1, 2]])
  uv = np.array([[0, 0], [1, 0], [0, 1]], float)
  h = np.full((4, 4), 255.0)
  for kwargs, parameter in ((dict(amount=1e308 * 10), "amount"), (dict(amount=3.5e38), "amount"),
                            (dict(uv=np.where(uv == 1, np.inf, uv)), "uv"),
                            (dict(vertices=vertices * 1e300), "vertices")):
    args = dict(vertices=vertices, uv=uv, amount=1.0) | kwargs
    with pytest.raises(relief.ReliefError) as caught:
      relief.displace(args["vertices"], faces, args["uv"], h, amount=args["amount"])
    assert caught.value.parameter == parameter


def test_shade_errors_name_the_parameter():
  h = np.tile(np.arange(8.0), (8, 1))
  for kwargs, parameter in ((dict(z_scale=1e39), "z_scale"), (dict(z_scale=1e19), "z_scale"),
                            (dict(mask=np.eye(8, dtype=bool)), "mask")):
    with pytest.raises(shading.ShadeError) as caught:
      shading.shade(h, **kwargs)
    assert caught.value.parameter == parameter
  bad = h.copy()
  bad[3, 3] = np.inf
  with pytest.raises(shading.ShadeError, match="height: 3 faces read NaN or Inf heights"):
    shading.shade(bad)
  assert np.all(np.isfinite(shading.shade(h, z_scale=1e18)))


def test_files_refuse_non_finite_meshes_complex_and_out_of_range_heights(tmp_path):
  faces = np.array([[0, 1, 2]])
  for name, vertices in (("inf.stl", [[0, 0, 0], [1, 0, 0], [0, np.inf, 0]]),
                         ("big.ply", [[0, 0, 0], [1, 0, 0], [0, 1e39, 0]]),
                         ("nan.obj", [[0, 0, 0], [1, 0, 0], [0, np.nan, 0]])):
    with pytest.raises(atomic.FormatError, match=f"{name}: 1 vertex coordinates are NaN, Inf"):
      formats.write_mesh(tmp_path / name, np.array(vertices), faces)
  with pytest.raises(atomic.FormatError, match="uv.obj: 1 UV coordinates are NaN"):
    formats.write_obj_with_uv(tmp_path / "uv.obj", np.eye(3), faces,
                              np.array([[0, 0], [1, 0], [np.nan, 1]]))
  assert list(tmp_path.iterdir()) == []
  np.save(tmp_path / "c.npy", np.ones((4, 4), np.complex128))
  with pytest.raises(atomic.FormatError, match="c.npy: holds complex128 values, not real heights"):
    formats.read_height(tmp_path / "c.npy")
  wide = np.ones((4, 4))
  wide[1, 2] = 1e300
  wide[0, 0] = np.nan  # no data: kept
  np.save(tmp_path / "wide.npy", wide)
  with pytest.raises(atomic.FormatError, match=r"wide.npy: 1 heights \(up to 1e\+300 levels\) "
                     "lie beyond float32's range"):
    formats.read_height(tmp_path / "wide.npy")
  wide[1, 2] = 5.0
  np.save(tmp_path / "wide.npy", wide)
  read = formats.read_height(tmp_path / "wide.npy")
  assert read.dtype == np.float32 and np.isnan(read[0, 0]) and read[1, 2] == 5.0
