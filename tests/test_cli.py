"""End-to-end tests of the `gdc` command (in-process through cli.main, plus real subprocesses)."""

import functools
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
import tifffile
import trimesh
from PIL import Image

from gdc_jax import checkpoint
from gdc_jax import cli
from gdc_jax import inference
from gdc_jax import io
from gdc_jax import models
from gdc_jax import relief

TINY = models.ModelConfig(width=8, depth=2)
VENV_BIN = Path(sys.executable).parent


@functools.partial(jax.jit, static_argnums=(0, 1, 2))  # one compile instead of op-by-op init
def _perturbed_params(config, seed=0, scale=0.1):
  params = models.init_params(models.make_model(config), jax.random.key(seed), patch=8)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
  return jax.tree_util.tree_unflatten(
      tree, [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])


def _relief(shape, seed=0):
  y, x = np.mgrid[:shape[0], :shape[1]]
  h = 90 + 60 * np.exp(-((x - shape[1] / 2) ** 2 + (y - shape[0] / 2) ** 2) / (shape[0] * shape[1] / 8))
  h = h + 5 * np.sin(x / 5.0 + seed)
  return np.clip(np.round(h), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
  path = tmp_path_factory.mktemp("model") / "tiny"
  params = _perturbed_params(TINY)
  checkpoint.save_model(path, params, TINY, {"note": "test"})
  return path


@pytest.fixture(scope="module")
def params(model_dir):
  return checkpoint.load_model(model_dir)[0]


@pytest.fixture
def gray_png(tmp_path):
  gray = _relief((40, 56))
  path = tmp_path / "in.png"
  Image.fromarray(gray).save(path)
  return path, gray


def _run(argv):
  return cli.main([str(a) for a in argv])


def _listing(folder):
  return sorted(p.name for p in Path(folder).iterdir())


# ----------------------------------------------------------------------------
# Working paths


@pytest.mark.parametrize("ext,atol", [(".png", 0.5 / 257 + 1e-4), (".exr", 0), (".tif", 0),
                                      (".npy", 0)])
def test_restore_round_trips_every_output_format(tmp_path, gray_png, model_dir, params, ext, atol):
  src, gray = gray_png
  out = tmp_path / f"out{ext}"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q"]) == 0
  want = inference.restore(gray, params, TINY)
  got = io.read_height(out)
  assert got.shape == gray.shape and got.dtype == np.float32
  np.testing.assert_allclose(got, want, rtol=0, atol=atol)
  if ext != ".png":
    np.testing.assert_array_equal(np.round(got), gray)
  assert (out.stat().st_mode & 0o777) != 0o600  # usual permissions, not mkstemp's


def test_restore_with_mesh_and_preview(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  mesh_path, preview = tmp_path / "relief.stl", tmp_path / "preview.png"
  assert _run(["restore", src, "-o", tmp_path / "h.exr", "--checkpoint", model_dir, "--mesh",
               mesh_path, "--z-scale", "0.5", "--base", "4", "--preview", preview]) == 0
  mesh = trimesh.load(mesh_path, process=False)
  # STL stores triangle soups; merging restores the shared vertices.
  mesh.merge_vertices()
  assert mesh.is_watertight and len(mesh.vertices) == relief.relief_vertex_count(*gray.shape)
  image = np.asarray(Image.open(preview))
  assert image.shape == (40, 2 * 56 + 8) and image.dtype == np.uint8


def test_gif_of_five_frames_gives_five_outputs(tmp_path, model_dir, params):
  frames = [_relief((24, 30), seed=k) for k in range(5)]
  src = tmp_path / "anim.gif"
  pil = [Image.fromarray(f) for f in frames]
  pil[0].save(src, save_all=True, append_images=pil[1:], duration=40, loop=0)
  out = tmp_path / "frames"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "--frame-format", "exr"]) == 0
  names = _listing(out)
  assert names == [f"anim_{k:04d}.exr" for k in range(5)]
  np.testing.assert_allclose(io.read_height(out / names[3]),
                             inference.restore(frames[3], params, TINY), atol=1e-6)
  assert not [p for p in _listing(tmp_path) if p.startswith(".")]  # no staging left


def test_mesh_command_solid_and_surface(tmp_path):
  height = np.random.default_rng(0).uniform(0, 30, (12, 17)).astype(np.float32)
  src = tmp_path / "h.exr"
  io.write_height(src, height)
  assert _run(["mesh", src, "-o", tmp_path / "m.ply", "--base", "2", "--pixel-size", "0.5"]) == 0
  mesh = trimesh.load(tmp_path / "m.ply", process=False)
  assert mesh.is_watertight and mesh.is_volume
  assert len(mesh.vertices) == relief.relief_vertex_count(12, 17)
  assert _run(["mesh", src, "-o", tmp_path / "s.obj", "--surface-only"]) == 0
  surface = trimesh.load(tmp_path / "s.obj", process=False)
  assert len(surface.vertices) == 12 * 17 and not surface.is_watertight


def test_displace_command_keeps_uvs_and_subdivides(tmp_path):
  base = trimesh.creation.box()
  uv = np.random.default_rng(0).uniform(0, 1, (len(base.vertices), 2))
  base_path = tmp_path / "base.obj"
  io.write_obj_with_uv(base_path, base.vertices, base.faces, uv)
  height = tmp_path / "h.npy"
  io.write_height(height, np.full((8, 8), 255.0, np.float32))
  out = tmp_path / "out.obj"
  assert _run(["displace", base_path, height, "-o", out, "--amount", "0.1", "--subdivide", "1"]) == 0
  mesh = io.read_mesh(out)
  assert len(mesh.faces) == 4 * len(base.faces)
  assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
  # Every point moved 0.1 outwards along its (pooled) normal: corners farther than 0.5·√3.
  assert np.linalg.norm(mesh.vertices, axis=1).max() > np.sqrt(3) / 2 + 0.05
  assert sorted(_listing(tmp_path)) == ["base.obj", "h.npy", "out.obj"]  # no .mtl, no texture


def test_shade_command(tmp_path):
  src = tmp_path / "h.tif"
  io.write_height(src, np.round(_relief((20, 25)).astype(np.float32)))
  assert _run(["shade", src, "-o", tmp_path / "p.png"]) == 0
  assert np.asarray(Image.open(tmp_path / "p.png")).shape == (20, 25)


# ----------------------------------------------------------------------------
# Input policy that succeeds with a warning


def test_rgb_with_equal_channels_is_read_as_gray(tmp_path, gray_png, model_dir, params, capsys):
  _, gray = gray_png
  src = tmp_path / "rgb.png"
  Image.fromarray(np.stack([gray] * 3, -1)).save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  assert "equal channels" in capsys.readouterr().err
  np.testing.assert_allclose(np.load(tmp_path / "o.npy"), inference.restore(gray, params, TINY))


def test_alpha_channel_is_the_validity_mask(tmp_path, gray_png, model_dir):
  _, gray = gray_png
  alpha = np.full(gray.shape, 255, np.uint8)
  alpha[:, :20] = 0
  src = tmp_path / "la.png"
  Image.fromarray(np.stack([gray, alpha], -1), mode="LA").save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  out = np.load(tmp_path / "o.npy")
  np.testing.assert_array_equal(out[:, :20], gray[:, :20])
  assert np.abs(out[:, 20:] - gray[:, 20:]).max() > 0.01


def test_16bit_input_passes_through_unless_forced(tmp_path, model_dir, capsys):
  values = (np.arange(30 * 40).reshape(30, 40) * 37 % 65536).astype(np.uint16)
  src = tmp_path / "deep.png"
  Image.fromarray(values).save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  assert "above 8-bit precision" in capsys.readouterr().err
  np.testing.assert_allclose(np.load(tmp_path / "o.npy"), values / 257.0, rtol=1e-6)
  assert _run(["restore", src, "-o", tmp_path / "f.npy", "--checkpoint", model_dir, "--force"]) == 0
  forced = np.load(tmp_path / "f.npy")
  np.testing.assert_array_equal(np.round(forced), np.round(values / 257.0))
  # 8-bit data stored as 16 bits (v = 257·g) is simply restored.
  src8 = tmp_path / "wide.png"
  Image.fromarray(_relief((30, 40)).astype(np.uint16) * 257).save(src8)
  assert _run(["restore", src8, "-o", tmp_path / "w.npy", "--checkpoint", model_dir]) == 0
  assert "holds 8-bit data" in capsys.readouterr().err


def test_image_smaller_than_a_tile_restores_whole(tmp_path, model_dir, params):
  gray = _relief((2, 2))
  src = tmp_path / "tiny.png"
  Image.fromarray(gray).save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  np.testing.assert_allclose(np.load(tmp_path / "o.npy"),
                             inference.restore_whole(gray, params, TINY), atol=1e-6)


# ----------------------------------------------------------------------------
# Bad inputs: one line `gdc: error: <file>: <reason>`, status 1, no output


def _write_png(path, array):
  Image.fromarray(array).save(path)
  return path


def _garbage(path):
  path.write_bytes(b"this is not an image at all" * 10)
  return path


def _truncated(path):
  full = path.with_name("full.png")
  _write_png(full, np.random.default_rng(0).integers(0, 256, (64, 64), np.uint8))
  path.write_bytes(full.read_bytes()[:400])
  full.unlink()
  return path


def _zero_size(path):
  tifffile.imwrite(path, np.zeros((0, 4), np.uint8))
  return path


def _nan_height(path):
  height = np.ones((6, 6), np.float32)
  height[2, 3] = np.nan
  io.write_height(path, height)
  return path


def _inf_height(path):
  height = np.ones((6, 6), np.float32)
  height[0, 0] = np.inf
  np.save(path, height)
  return path


def _other_architecture(folder):
  # width-8 params recorded as width 16: loading must refuse.
  checkpoint.save_model(folder, _perturbed_params(TINY), models.ModelConfig(width=16, depth=2))
  return folder


BAD_RESTORE = [
    ("garbage.png", _garbage, [], "not a readable image"),
    ("truncated.png", _truncated, [], "truncated"),
    ("notes.txt", lambda p: p.write_text("hi") or p, [], "unsupported input format"),
    ("empty.tif", _zero_size, [], "zero-size"),
    ("line.png", lambda p: _write_png(p, np.zeros((1, 30), np.uint8)), [], "minimum 2x2"),
    ("color.png", lambda p: _write_png(p, np.random.default_rng(0).integers(0, 256, (9, 9, 3),
                                                                           np.uint8)), [],
     "color image"),
    ("clear.png", lambda p: _write_png(p, np.zeros((9, 9, 4), np.uint8)), [], "alpha channel is zero"),
    ("big.png", lambda p: _write_png(p, np.zeros((20, 20), np.uint8)), ["--max-pixels", "300"],
     "exceeds --max-pixels 300"),
    ("big.tif", lambda p: tifffile.imwrite(p, np.zeros((20, 20), np.uint8)) or p,
     ["--max-pixels", "3e2"], "exceeds --max-pixels 300"),
    ("bomb.png", lambda p: _write_png(p, np.zeros((20, 20), np.uint8)), ["--max-pixels", "100"],
     "exceeds --max-pixels 100 by more than twice"),
]


@pytest.mark.parametrize("name,make,extra,reason", BAD_RESTORE, ids=[b[0] for b in BAD_RESTORE])
def test_bad_restore_inputs_fail_cleanly(tmp_path, model_dir, capsys, name, make, extra, reason):
  src = make(tmp_path / name)
  before = _listing(tmp_path)
  code = _run(["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", model_dir,
               "--mesh", tmp_path / "m.stl", "--preview", tmp_path / "p.png", *extra])
  err = capsys.readouterr().err.strip().splitlines()
  assert code == 1
  assert len(err) == 1 and err[0].startswith(f"gdc: error: {src}: ") and reason in err[0], err
  assert _listing(tmp_path) == before


def test_pixel_limit_is_restored_after_the_command(tmp_path, gray_png, model_dir):
  limit = Image.MAX_IMAGE_PIXELS
  src, _ = gray_png
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir,
               "--max-pixels", "1e4"]) == 0
  assert Image.MAX_IMAGE_PIXELS == limit


def test_checkpoint_of_another_architecture_is_refused(tmp_path, gray_png, capsys):
  src, _ = gray_png
  bad = _other_architecture(tmp_path / "wrong_model")
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", bad]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and err[0].startswith(f"gdc: error: {bad}") and "width 16" in err[0]
  assert _listing(tmp_path) == before


def test_missing_default_weights_say_how_to_train(tmp_path, gray_png, capsys, monkeypatch):
  monkeypatch.setattr(cli, "DEFAULT_WEIGHTS", tmp_path / "no_weights")
  src, _ = gray_png
  assert _run(["restore", src, "-o", tmp_path / "out.exr"]) == 1
  err = capsys.readouterr().err.strip()
  assert "python -m experiments.train --config experiments/configs/tiny.py" in err
  assert "--checkpoint" in err and not (tmp_path / "out.exr").exists()


def test_output_folder_that_does_not_exist(tmp_path, gray_png, model_dir, capsys):
  src, _ = gray_png
  for argv in (["restore", src, "-o", tmp_path / "nope" / "out.exr", "--checkpoint", model_dir],
               ["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", model_dir,
                "--mesh", tmp_path / "nope" / "m.stl"],
               ["mesh", src, "-o", tmp_path / "nope" / "m.stl"]):
    before = _listing(tmp_path)
    assert _run(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]
    assert _listing(tmp_path) == before


@pytest.mark.parametrize("make", [_nan_height, _inf_height], ids=["nan", "inf"])
def test_non_finite_heights_are_refused_by_mesh_and_displace(tmp_path, capsys, make):
  height = make(tmp_path / ("h.exr" if make is _nan_height else "h.npy"))
  base = tmp_path / "base.obj"
  box = trimesh.creation.box()
  io.write_obj_with_uv(base, box.vertices, box.faces, np.zeros((len(box.vertices), 2)))
  before = _listing(tmp_path)
  for argv in (["mesh", height, "-o", tmp_path / "m.stl"],
               ["displace", base, height, "-o", tmp_path / "d.obj"]):
    assert _run(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"gdc: error: {height}: ") and "NaN or Inf" in err[0]
  assert _listing(tmp_path) == before


def test_displace_needs_uvs(tmp_path, capsys):
  base = tmp_path / "base.stl"
  box = trimesh.creation.box()
  io.write_mesh(base, box.vertices, box.faces)
  height = tmp_path / "h.npy"
  io.write_height(height, np.zeros((4, 4), np.float32))
  assert _run(["displace", base, height, "-o", tmp_path / "d.obj"]) == 1
  assert "no UV" in capsys.readouterr().err
  assert not (tmp_path / "d.obj").exists()


def test_animated_gif_to_a_file_is_refused(tmp_path, model_dir, capsys):
  src = tmp_path / "anim.gif"
  pil = [Image.fromarray(_relief((10, 12), seed=k)) for k in range(3)]
  pil[0].save(src, save_all=True, append_images=pil[1:])
  (tmp_path / "exists.txt").write_text("x")
  assert _run(["restore", src, "-o", tmp_path / "exists.txt", "--checkpoint", model_dir]) == 1
  assert "folder of frames" in capsys.readouterr().err


# ----------------------------------------------------------------------------
# Real processes


def test_gdc_console_script_runs(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  script = VENV_BIN / "gdc"
  if not script.exists():
    pytest.skip(f"{script} not installed (pip install -e .)")
  out = tmp_path / "out.exr"
  proc = subprocess.run([str(script), "restore", str(src), "-o", str(out), "--checkpoint",
                         str(model_dir), "-q"], capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr
  np.testing.assert_array_equal(np.round(io.read_height(out)), gray)


def test_missing_input_file(tmp_path, capsys):
  assert _run(["restore", tmp_path / "missing.png", "-o", tmp_path / "out.exr"]) == 1
  assert capsys.readouterr().err.strip() == f"gdc: error: {tmp_path / 'missing.png'}: no such file"


@pytest.mark.slow
def test_3600x2500_restores_in_bounded_memory(tmp_path, model_dir):
  src = tmp_path / "large.png"
  rng = np.random.default_rng(0)
  Image.fromarray(rng.integers(0, 256, (2500, 3600), np.uint8)).save(src, compress_level=1)
  out = tmp_path / "large.npy"
  code = textwrap.dedent(f"""
      import resource, sys
      from gdc_jax import cli
      code = cli.main(["restore", {str(src)!r}, "-o", {str(out)!r}, "--checkpoint",
                       {str(model_dir)!r}, "-q"])
      print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux
      sys.exit(code)
  """)
  proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                        env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert proc.returncode == 0, proc.stderr
  peak_bytes = int(proc.stdout.split()[-1]) * 1024
  assert peak_bytes < 3e9, f"peak RSS {peak_bytes / 1e9:.2f} GB"
  assert np.load(out, mmap_mode="r").shape == (2500, 3600)
