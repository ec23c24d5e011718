"""End-to-end tests of the `gdc` command (in-process through cli.main, plus real subprocesses)."""

import argparse
import errno
import functools
import importlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import tifffile
import trimesh
from PIL import Image

from gdc_jax.restoration import registry
from gdc_jax.restoration import checkpoint
from gdc_jax.apps import cli
from gdc_jax.apps import flags
from gdc_jax.apps import height_commands
from gdc_jax.restoration import inference
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import input_policy
from gdc_jax.core import models
from gdc_jax.surfaces import relief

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
  return checkpoint.read_model(model_dir)[0]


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
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q", "--units", "levels"]) == 0
  want = inference.tiled_restore(gray, params, TINY)
  got = formats.read_height(out)
  assert got.shape == gray.shape and got.dtype == np.float32
  np.testing.assert_allclose(got, want, rtol=0, atol=atol)
  if ext != ".png":
    np.testing.assert_array_equal(np.round(got), gray)
  assert (out.stat().st_mode & 0o777) != 0o600  # usual permissions, not mkstemp's


def test_restore_ensemble_flag_matches_library(tmp_path, gray_png, model_dir, params):
  src, gray = gray_png
  out = tmp_path / "ens.exr"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q", "--units", "levels",
               "--ensemble"]) == 0
  want = inference.tiled_restore(gray, params, TINY, ensemble=True)
  np.testing.assert_allclose(formats.read_height(out), want, rtol=0, atol=1e-6)
  np.testing.assert_array_equal(np.round(formats.read_height(out)), gray)


def test_restore_with_mesh_and_preview(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  mesh_path, preview = tmp_path / "relief.stl", tmp_path / "preview.png"
  assert _run(["restore", src, "-o", tmp_path / "h.exr", "--checkpoint", model_dir, "--mesh",
               mesh_path, "--z-scale", "0.5", "--base", "4", "--preview", preview]) == 0
  mesh = trimesh.load(mesh_path, process=False)
  # STL stores triangle soups; merging restores the shared vertices.
  mesh.merge_vertices()
  # Simplified to 0.1 gray level (x z-scale) by default: far fewer than the grid's vertices.
  assert mesh.is_watertight and len(mesh.vertices) < relief.relief_vertex_count(*gray.shape)
  image = np.asarray(Image.open(preview))
  # The two lit panels, under a band with their captions ("before: 8-bit input", "after: ...").
  assert image.shape[0] > 40 and image.shape[1] == 2 * 56 + 8 and image.dtype == np.uint8


def test_gif_of_five_frames_gives_five_outputs(tmp_path, model_dir, params):
  frames = [_relief((24, 30), seed=k) for k in range(5)]
  src = tmp_path / "anim.gif"
  pil = [Image.fromarray(f) for f in frames]
  pil[0].save(src, save_all=True, append_images=pil[1:], duration=40, loop=0)
  out = tmp_path / "frames"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "--frame-format", "exr",
               "--units", "levels"]) == 0
  names = _listing(out)
  assert names == [f"anim_{k:04d}.exr" for k in range(5)]
  np.testing.assert_allclose(formats.read_height(out / names[3]),
                             inference.tiled_restore(frames[3], params, TINY), atol=1e-6)
  assert not [p for p in _listing(tmp_path) if p.startswith(".")]  # no staging left


def test_mesh_command_solid_and_surface(tmp_path):
  height = np.random.default_rng(0).uniform(0, 30, (12, 17)).astype(np.float32)
  src = tmp_path / "h.exr"
  formats.write_height(src, height)
  assert _run(["mesh", src, "-o", tmp_path / "m.ply", "--base", "2", "--pixel-size", "0.5",
               "--max-error", "0"]) == 0
  mesh = trimesh.load(tmp_path / "m.ply", process=False)
  assert mesh.is_watertight and mesh.is_volume
  assert len(mesh.vertices) == relief.relief_vertex_count(12, 17)
  assert _run(["mesh", src, "-o", tmp_path / "s.obj", "--surface-only", "--max-error", "0"]) == 0
  surface = trimesh.load(tmp_path / "s.obj", process=False)
  assert len(surface.vertices) == 12 * 17 and not surface.is_watertight


def test_displace_command_keeps_uvs_and_subdivides(tmp_path):
  base = trimesh.creation.box()
  uv = np.random.default_rng(0).uniform(0, 1, (len(base.vertices), 2))
  base_path = tmp_path / "base.obj"
  formats.write_obj_with_uv(base_path, base.vertices, base.faces, uv)
  height = tmp_path / "h.npy"
  formats.write_height(height, np.full((8, 8), 255.0, np.float32))
  out = tmp_path / "out.obj"
  assert _run(["displace", base_path, height, "-o", out, "--amount", "0.1", "--subdivide", "1"]) == 0
  mesh = formats.read_mesh(out)
  assert len(mesh.faces) == 4 * len(base.faces)
  assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
  # Every point moved 0.1 outwards along its (pooled) normal: corners farther than 0.5·√3.
  assert np.linalg.norm(mesh.vertices, axis=1).max() > np.sqrt(3) / 2 + 0.05
  assert sorted(_listing(tmp_path)) == ["base.obj", "h.npy", "out.obj"]  # no .mtl, no texture


def test_shade_command(tmp_path):
  src = tmp_path / "h.tif"
  formats.write_height(src, np.round(_relief((20, 25)).astype(np.float32)))
  assert _run(["shade", src, "-o", tmp_path / "p.png"]) == 0
  assert np.asarray(Image.open(tmp_path / "p.png")).shape == (20, 25)


# ----------------------------------------------------------------------------
# Input policy that succeeds with a warning


def test_rgb_with_equal_channels_is_read_as_gray(tmp_path, gray_png, model_dir, params, capsys):
  _, gray = gray_png
  src = tmp_path / "rgb.png"
  Image.fromarray(np.stack([gray] * 3, -1)).save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir,
               "--units", "levels"]) == 0
  assert "equal channels" in capsys.readouterr().err
  np.testing.assert_allclose(np.load(tmp_path / "o.npy"), inference.tiled_restore(gray, params, TINY))


def test_alpha_channel_is_the_validity_mask(tmp_path, gray_png, model_dir):
  _, gray = gray_png
  alpha = np.full(gray.shape, 255, np.uint8)
  alpha[:, :20] = 0
  src = tmp_path / "la.png"
  Image.fromarray(np.stack([gray, alpha], -1), mode="LA").save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir,
               "--units", "levels"]) == 0
  out = np.load(tmp_path / "o.npy")
  np.testing.assert_array_equal(out[:, :20], gray[:, :20])
  assert np.abs(out[:, 20:] - gray[:, 20:]).max() > 0.01


def test_16bit_input_passes_through_unless_forced(tmp_path, model_dir, capsys):
  values = (np.arange(30 * 40).reshape(30, 40) * 37 % 65536).astype(np.uint16)
  src = tmp_path / "deep.png"
  Image.fromarray(values).save(src)
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  assert "above 8-bit precision" in capsys.readouterr().err
  # Fractions of the 16-bit full scale: v / 65535 (the default units).
  np.testing.assert_allclose(np.load(tmp_path / "o.npy"), values / 65535.0, rtol=1e-6)
  assert _run(["restore", src, "-o", tmp_path / "f.npy", "--checkpoint", model_dir, "--force",
               "--units", "levels"]) == 0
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
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir,
               "--units", "levels"]) == 0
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
  formats.write_height(path, height)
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
    ("notes.txt", lambda p: (p.write_text("hi"), p)[1], [], "unsupported input format"),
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
     "exceeds --max-pixels 100"),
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


def test_pillow_pixel_limit_is_left_alone(tmp_path, gray_png, model_dir, monkeypatch, recwarn):
  # A limit below Pillow's own (and an image between them) must not trip Pillow's check.
  monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)
  src, _ = gray_png  # 56 x 40 = 2240 pixels: over Pillow's 2 x 1000
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir,
               "--max-pixels", "1e4"]) == 0
  assert Image.MAX_IMAGE_PIXELS == 1000
  assert not [w for w in recwarn if issubclass(w.category, Image.DecompressionBombWarning)]


def test_checkpoint_of_another_architecture_is_refused(tmp_path, gray_png, capsys):
  src, _ = gray_png
  bad = _other_architecture(tmp_path / "wrong_model")
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", bad]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and err[0].startswith(f"gdc: error: {bad}") and "width 16" in err[0]
  assert _listing(tmp_path) == before


def test_missing_default_weights_say_how_to_train(tmp_path, gray_png, capsys, monkeypatch):
  monkeypatch.setattr(registry, "WEIGHTS_DIR", tmp_path / "no_weights")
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
  formats.write_obj_with_uv(base, box.vertices, box.faces, np.zeros((len(box.vertices), 2)))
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
  formats.write_mesh(base, box.vertices, box.faces)
  height = tmp_path / "h.npy"
  formats.write_height(height, np.zeros((4, 4), np.float32))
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


@pytest.mark.slow
def test_gdc_console_script_runs(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  script = VENV_BIN / "gdc"
  assert script.exists(), f"{script} is not installed: the README's install line makes it"
  out = tmp_path / "out.exr"
  proc = subprocess.run([str(script), "restore", str(src), "-o", str(out), "--checkpoint",
                         str(model_dir), "-q"], capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr
  np.testing.assert_array_equal(np.round(formats.read_height(out)), gray)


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
      from gdc_jax.apps import cli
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


# ----------------------------------------------------------------------------
# Nothing a user had is lost (issue 18): outputs as a set, inputs never clobbered


def _hidden(folder):
  return [name for name in _listing(folder) if name.startswith(".")]


def test_previous_output_survives_a_failing_later_step(tmp_path, gray_png, model_dir, monkeypatch,
                                                       capsys):
  src, _ = gray_png
  old = tmp_path / "old.png"
  old.write_bytes(b"the user's previous version")
  def failing_mesh(path, height, args, *, name=None):
    Path(path).write_bytes(b"half a mesh")
    raise flags.CliError(f"{name}: mesh step failed")
  monkeypatch.setattr(height_commands, "write_relief", failing_mesh)
  assert _run(["restore", src, "-o", old, "--checkpoint", model_dir, "--mesh", tmp_path / "m.stl",
               "--preview", tmp_path / "p.png", "-q"]) == 1
  assert "mesh step failed" in capsys.readouterr().err
  assert old.read_bytes() == b"the user's previous version"
  assert _listing(tmp_path) == ["in.png", "old.png"]


def test_mesh_base_is_checked_before_any_work(tmp_path, model_dir, monkeypatch, capsys):
  src = _write_png(tmp_path / "in.png", np.zeros((8, 8), np.uint8))  # lowest level 0
  old = tmp_path / "old.exr"
  old.write_bytes(b"previous")
  monkeypatch.setattr(registry, "load_model", lambda *_: pytest.fail("inference ran"))
  assert _run(["restore", src, "-o", old, "--checkpoint", model_dir, "--mesh", tmp_path / "m.stl",
               "--base", "0.2"]) == 1
  assert "--base 0.2 leaves no solid" in capsys.readouterr().err
  assert old.read_bytes() == b"previous" and _listing(tmp_path) == ["in.png", "old.exr"]


def test_full_disk_leaves_no_partial_file_and_one_line(tmp_path, gray_png, model_dir, monkeypatch,
                                                       capsys):
  src, _ = gray_png
  out = tmp_path / "out.npy"
  out.write_bytes(b"previous")
  def full_disk_save(f, *a, **k):
    f.write(b"\x93NUMPY partial")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
  monkeypatch.setattr(np, "save", full_disk_save)
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q"]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err == [f"gdc: error: {out}: No space left on device"]
  assert out.read_bytes() == b"previous" and _listing(tmp_path) == ["in.png", "out.npy"]


def test_permission_denied_while_writing_is_one_line(tmp_path, monkeypatch, capsys):
  src = tmp_path / "h.npy"
  formats.write_height(src, np.zeros((4, 4), np.float32))
  def denied(*a, **k):
    raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / ".p.x.tmp.png"))
  monkeypatch.setattr(atomic.tempfile, "mkstemp", denied)
  assert _run(["shade", src, "-o", tmp_path / "p.png"]) == 1
  assert capsys.readouterr().err.strip() == f"gdc: error: {tmp_path / 'p.png'}: Permission denied"


@pytest.mark.parametrize("case", ["restore_in_place", "preview_is_output", "symlink_to_input",
                                  "displace_in_place", "shade_in_place"])
def test_outputs_never_clobber_inputs(tmp_path, gray_png, model_dir, capsys, case):
  src, _ = gray_png
  base = tmp_path / "base.obj"
  box = trimesh.creation.box()
  formats.write_obj_with_uv(base, box.vertices, box.faces, np.zeros((len(box.vertices), 2)))
  height = tmp_path / "h.png"
  formats.write_height(height, np.full((6, 6), 3.0, np.float32))
  (tmp_path / "link.png").symlink_to(src)
  argv = {
      "restore_in_place": ["restore", src, "-o", src],
      "preview_is_output": ["restore", src, "-o", tmp_path / "o.png", "--preview",
                            tmp_path / "sub" / ".." / "o.png"],
      "symlink_to_input": ["restore", src, "-o", tmp_path / "link.png"],
      "displace_in_place": ["displace", base, height, "-o", base],
      "shade_in_place": ["shade", height, "-o", height],
  }[case]
  (tmp_path / "sub").mkdir()
  before = {p: p.read_bytes() for p in (src, base, height)}
  assert _run([*argv, "--checkpoint", model_dir] if argv[0] == "restore" else argv) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and ("is the input" in err[0] or "name the same file" in err[0]), err
  assert {p: p.read_bytes() for p in before} == before
  assert not (tmp_path / "o.png").exists() and not _hidden(tmp_path)


def test_an_unrelated_existing_output_is_replaced(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  out = tmp_path / "out.exr"
  out.write_bytes(b"old")
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q"]) == 0
  np.testing.assert_array_equal(np.round(formats.read_height(out)), gray)


BAD_FLAGS = [
    ("mesh", "--z-scale", "nan"), ("mesh", "--z-scale", "0"), ("mesh", "--pixel-size", "-1"),
    ("mesh", "--base", "-300"), ("displace", "--amount", "inf"), ("displace", "--amount", "0"),
    ("displace", "--subdivide", "14"), ("displace", "--subdivide", "-1"),
    ("shade", "--elevation", "nan"), ("shade", "--elevation", "100"), ("shade", "--azimuth", "inf"),
    ("shade", "--shade-z-scale", "0"), ("restore", "--batch-size", "0"),
    ("restore", "--max-pixels", "inf"), ("restore", "--max-pixels", "1.5"), ("restore", "--tile", "0"),
]


@pytest.mark.parametrize("command,flag,value", BAD_FLAGS, ids=[f"{f}={v}" for _, f, v in BAD_FLAGS])
def test_bad_numeric_flags_are_refused_at_parse_time(tmp_path, capsys, command, flag, value):
  positional = {"mesh": ["h.exr"], "displace": ["b.obj", "h.exr"], "shade": ["h.exr"],
                "restore": ["in.png"]}[command]
  with pytest.raises(SystemExit) as exit_info:
    _run([command, *positional, "-o", tmp_path / "x.obj", f"{flag}={value}"])
  assert exit_info.value.code == 2
  assert f"argument {flag}" in capsys.readouterr().err
  assert _listing(tmp_path) == []


def test_subdivision_beyond_the_face_budget_is_refused(tmp_path, monkeypatch, capsys):
  base = tmp_path / "base.obj"
  box = trimesh.creation.box()
  formats.write_obj_with_uv(base, box.vertices, box.faces, np.zeros((len(box.vertices), 2)))
  height = tmp_path / "h.npy"
  formats.write_height(height, np.zeros((4, 4), np.float32))
  monkeypatch.setattr(height_commands, "MAX_DISPLACED_FACES", 100)
  assert _run(["displace", base, height, "-o", tmp_path / "d.obj", "--subdivide", "2"]) == 1
  assert "would make 192 faces" in capsys.readouterr().err


# ----------------------------------------------------------------------------
# Multi-frame inputs


def _frames(k=3, shape=(12, 14)):
  return [_relief(shape, seed=s) for s in range(k)]


def _apng(path, frames):
  pil = [Image.fromarray(f) for f in frames]
  pil[0].save(path, save_all=True, append_images=pil[1:])
  return path


@pytest.mark.parametrize("kind", ["tiff", "apng"])
def test_multi_frame_inputs_restore_frame_by_frame(tmp_path, model_dir, params, kind):
  frames = _frames()
  src = tmp_path / ("stack.tif" if kind == "tiff" else "anim.png")
  if kind == "tiff":
    tifffile.imwrite(src, np.stack(frames), photometric="minisblack")  # pages, not RGB planes
  else:
    _apng(src, frames)
  out = tmp_path / "frames"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "--frame-format", "npy",
               "--units", "levels"]) == 0
  assert _listing(out) == [f"{src.stem}_{k:04d}.npy" for k in range(3)]
  np.testing.assert_allclose(np.load(out / f"{src.stem}_0002.npy"),
                             inference.tiled_restore(frames[2], params, TINY), atol=1e-6)


def test_animated_input_to_a_file_name_is_refused(tmp_path, model_dir, capsys):
  src = _apng(tmp_path / "anim.png", _frames())
  assert _run(["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", model_dir]) == 1
  err = capsys.readouterr().err
  assert "3 frames" in err and "folder" in err
  assert _listing(tmp_path) == ["anim.png"]


def test_existing_frames_are_replaced_as_a_set(tmp_path, model_dir):
  src = _apng(tmp_path / "anim.png", _frames())
  out = tmp_path / "frames"
  out.mkdir()
  (out / "anim_0001.png").write_bytes(b"old frame")
  (out / "notes.txt").write_text("mine")
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir]) == 0
  assert _listing(out) == ["anim_0000.png", "anim_0001.png", "anim_0002.png", "notes.txt"]
  assert formats.read_height(out / "anim_0001.png").shape == (12, 14)


# ----------------------------------------------------------------------------
# Messages that say what is wrong


def test_planar_rgb_tiff_is_a_color_image(tmp_path, model_dir, capsys):
  src = tmp_path / "planar.tif"
  tifffile.imwrite(src, np.random.default_rng(0).integers(0, 256, (3, 64, 64), np.uint8),
                   photometric="rgb", planarconfig="separate")
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--checkpoint", model_dir]) == 1
  err = capsys.readouterr().err
  assert "color image" in err and "64 channels" not in err


def test_a_folder_of_inputs_needs_an_output_folder(tmp_path, capsys):
  (tmp_path / "in.png").mkdir()
  assert _run(["restore", tmp_path / "in.png", "-o", tmp_path / "o.exr"]) == 1
  assert capsys.readouterr().err.strip() == (
      f"gdc: error: {tmp_path / 'o.exr'}: several inputs (or a folder or glob) are written to a "
      f"folder; give -o {tmp_path / 'o.exr'}/ (an existing folder, or a new one with a trailing "
      "slash)")


def test_jpeg_model_goes_by_content_not_name(tmp_path, gray_png, model_dir, capsys, monkeypatch):
  _, gray = gray_png
  png_named_jpg = tmp_path / "a.jpg"
  Image.fromarray(gray).save(png_named_jpg, format="PNG")
  jpeg_named_png = tmp_path / "b.png"
  Image.fromarray(gray).save(jpeg_named_png, format="JPEG")
  picked = []
  monkeypatch.setattr(registry, "auto_model", lambda bits, jpeg: picked.append(jpeg) or str(model_dir))
  assert _run(["restore", png_named_jpg, "-o", tmp_path / "a.npy"]) == 0
  assert _run(["restore", jpeg_named_png, "-o", tmp_path / "b.npy"]) == 0
  assert picked == [False, True]  # auto picks the JPEG model for JPEG content only
  assert "warning" not in capsys.readouterr().err  # JPEG is no longer out of scope: no warning


def test_whole_floats_out_of_range_are_not_called_high_precision(tmp_path, model_dir, capsys):
  src = tmp_path / "wide.tif"
  tifffile.imwrite(src, np.arange(-20, 1000, 17, dtype=np.float32)[:48].reshape(6, 8))
  assert _run(["restore", src, "-o", tmp_path / "o.npy", "--checkpoint", model_dir]) == 0
  err = capsys.readouterr().err
  assert "outside the 8-bit range" in err and "above 8-bit precision" not in err


def test_no_pillow_bomb_warning_before_the_real_error(tmp_path, monkeypatch, capsys, recwarn):
  monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 50)
  src = _write_png(tmp_path / "big.png", np.zeros((20, 20), np.uint8))
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--max-pixels", "300"]) == 1
  assert "exceeds --max-pixels 300" in capsys.readouterr().err
  assert not [w for w in recwarn if issubclass(w.category, Image.DecompressionBombWarning)]


@pytest.mark.parametrize("case", ["directory", "name_too_long"])
def test_unwritable_targets_are_one_line_errors(tmp_path, gray_png, model_dir, capsys, case):
  src, _ = gray_png
  out = tmp_path / ("outdir" if case == "directory" else "n" * 300 + ".exr")
  if case == "directory":  # an existing folder: the output is outdir/in.png, here a folder too
    (out / "in.png").mkdir(parents=True)
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and ("is a directory" in err[0] or "too long" in err[0]), err


def test_corrupt_model_json_is_one_line(tmp_path, gray_png, model_dir, capsys):
  src, _ = gray_png
  bad = tmp_path / "bad_model"
  shutil.copytree(model_dir, bad)
  record = json.loads((bad / "model.json").read_text())
  record["model"]["input_scale"] = float("nan")
  (bad / "model.json").write_text(json.dumps(record))
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--checkpoint", bad]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err == [f"gdc: error: {bad / 'model.json'}: field model.input_scale must be a finite "
                 "number, got nan"]


# ----------------------------------------------------------------------------
# Interruptions, leftovers, --debug


def test_ctrl_c_exits_130_and_leaves_nothing(tmp_path, gray_png, model_dir, monkeypatch, capsys):
  src, _ = gray_png
  def interrupted(*_):
    assert _hidden(tmp_path)  # the outputs' temporaries are reserved by now
    raise KeyboardInterrupt
  monkeypatch.setattr(registry, "load_model", interrupted)
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--mesh", tmp_path / "m.stl"]) == 130
  assert capsys.readouterr().err.strip() == "gdc: interrupted"
  assert _listing(tmp_path) == ["in.png"]


def test_sigterm_cleans_up_and_exits_143(tmp_path, gray_png, model_dir, monkeypatch, capsys):
  src, _ = gray_png
  def terminated(*_):
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)
    pytest.fail("SIGTERM did not interrupt")
  monkeypatch.setattr(registry, "load_model", terminated)
  previous = signal.getsignal(signal.SIGTERM)
  assert _run(["restore", src, "-o", tmp_path / "o.exr"]) == 143
  assert capsys.readouterr().err.strip() == "gdc: terminated"
  assert _listing(tmp_path) == ["in.png"] and signal.getsignal(signal.SIGTERM) is previous


def test_stale_temporaries_of_a_killed_run_are_removed(tmp_path, gray_png, model_dir):
  src, _ = gray_png
  stale, fresh = tmp_path / ".out.abcd1234.tmp.exr", tmp_path / ".out.wxyz5678.tmp.exr"
  other = tmp_path / ".out.notours.tmp.exr"
  for path in (stale, fresh, other):
    path.write_bytes(b"x")
  os.utime(stale, (time.time() - 3600,) * 2)
  os.utime(other, (time.time() - 3600,) * 2)
  assert _run(["restore", src, "-o", tmp_path / "out.exr", "--checkpoint", model_dir, "-q"]) == 0
  assert not stale.exists() and fresh.exists() and other.exists()


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_shows_the_traceback(tmp_path, monkeypatch, capsys, how):
  if how == "env":
    monkeypatch.setenv("GDC_DEBUG", "1")
  argv = ["restore", tmp_path / "missing.png", "-o", tmp_path / "o.exr"]
  assert _run(argv + (["--debug"] if how == "flag" else [])) == 1
  err = capsys.readouterr().err
  assert "Traceback" in err and err.strip().endswith("no such file")


# ----------------------------------------------------------------------------
# Many inputs into a folder (issue 15)


def _maps(folder, count, shape=(20, 24), stem="map"):
  folder.mkdir(exist_ok=True)
  return [_write_png(folder / f"{stem}{k}.png", _relief(shape, seed=k)) for k in range(count)]


def test_batch_restores_files_folders_and_globs_with_one_compilation(tmp_path, model_dir, params):
  maps = _maps(tmp_path / "maps", 3)
  _maps(tmp_path / "more", 2, stem="extra")
  (tmp_path / "more" / "notes.txt").write_text("not matched by the glob")
  outdir = tmp_path / "out"
  apply = inference._jitted_apply(TINY)  # pylint: disable=protected-access
  compiled_before = apply._cache_size()  # pylint: disable=protected-access
  assert _run(["restore", tmp_path / "maps", str(tmp_path / "more" / "*.png"), maps[0],
               "-o", f"{outdir}/", "--format", "exr", "--checkpoint", model_dir, "-q"]) == 0
  # Five images of one size (map0 named twice is restored once): one compilation.
  assert _listing(outdir) == ["extra0.exr", "extra1.exr", "map0.exr", "map1.exr", "map2.exr"]
  assert apply._cache_size() - compiled_before <= 1  # pylint: disable=protected-access
  np.testing.assert_allclose(formats.read_height(outdir / "map1.exr"),
                             inference.tiled_restore(_relief((20, 24), seed=1), params, TINY), atol=3e-5)


def test_batch_with_a_corrupt_file_writes_the_others_and_exits_1(tmp_path, model_dir, capsys):
  maps = _maps(tmp_path / "maps", 3)
  bad = _garbage(tmp_path / "maps" / "bad.png")
  outdir = tmp_path / "out"
  outdir.mkdir()
  assert _run(["restore", tmp_path / "maps", "-o", outdir, "--checkpoint", model_dir, "-q",
               "--mesh", "stl", "--preview", "png"]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err[0].startswith(f"gdc: error: {bad}: not a readable image"), err
  assert err[-1].startswith(f"gdc: restored 3 of 4 into {outdir}; failed: {bad} (not a readable "
                            "image"), err
  assert len(err) == 2
  assert _listing(outdir) == sorted(f"map{k}{suffix}" for k in range(3)
                                    for suffix in (".png", ".stl", "_preview.png"))
  assert formats.read_height(outdir / "map2.png").shape == (20, 24)
  del maps


def test_batch_outputs_that_collide_or_clobber_are_refused_before_any_work(tmp_path, model_dir,
                                                                             monkeypatch, capsys):
  folder = tmp_path / "maps"
  folder.mkdir()
  a_png = _write_png(folder / "a.png", _relief((12, 12)))
  a_tif = folder / "a.tif"
  tifffile.imwrite(a_tif, _relief((12, 12), seed=1))
  monkeypatch.setattr(registry, "load_model", lambda *_: pytest.fail("inference ran"))
  assert _run(["restore", a_png, a_tif, "-o", f"{tmp_path / 'out'}/", "--format", "exr"]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "name the same file" in err[0] and "a.png" in err[0] and "a.tif" in err[0]
  assert not (tmp_path / "out").exists()
  assert _run(["restore", a_png, a_tif, "-o", folder]) == 1  # png into its own folder
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "is the input" in err[0], err
  assert _run(["restore", a_png, a_tif, "-o", tmp_path / "o.exr"]) == 1
  assert "give -o" in capsys.readouterr().err
  assert _run(["restore", a_png, a_tif, "-o", f"{tmp_path}/", "--mesh", "m.stl"]) == 1
  assert "--mesh takes a format" in capsys.readouterr().err
  assert _listing(folder) == ["a.png", "a.tif"]


def test_one_input_into_an_existing_folder(tmp_path, gray_png, model_dir):
  src, gray = gray_png
  outdir = tmp_path / "out"
  outdir.mkdir()
  assert _run(["restore", src, "-o", outdir, "--format", "tif", "--checkpoint", model_dir,
               "-q"]) == 0
  assert _listing(outdir) == ["in.tif"]
  np.testing.assert_array_equal(np.round(formats.read_height(outdir / "in.tif")), gray)
  assert _run(["restore", src, "-o", f"{tmp_path / 'new'}/", "--checkpoint", model_dir, "-q"]) == 0
  assert _listing(tmp_path / "new") == ["in.png"]  # a trailing slash makes the folder
  assert _run(["restore", src, "-o", tmp_path / "x.exr", "--format", "npy"]) == 1


# ----------------------------------------------------------------------------
# Units of float outputs (issue 15)


def test_default_exr_is_in_fractions_and_meshes_as_before(tmp_path, gray_png, model_dir, params):
  import OpenEXR  # pylint: disable=g-import-not-at-top

  src, gray = gray_png
  assert _run(["restore", src, "-o", tmp_path / "f.exr", "--checkpoint", model_dir, "-q"]) == 0
  with OpenEXR.File(str(tmp_path / "f.exr")) as f:
    raw, header = np.array(f.channels()["Y"].pixels), dict(f.header())
  assert header["gdc_units"] == "fraction" and header["gdc_full_scale"] == 255.0
  want = inference.tiled_restore(gray, params, TINY)
  np.testing.assert_allclose(raw, want / 255.0, rtol=1e-6)
  assert 0 <= raw.min() and raw.max() <= 1
  levels = tmp_path / "l.exr"
  formats.write_height(levels, want)  # gray levels, as EXRs were written before
  for name in ("f", "l"):
    assert _run(["mesh", tmp_path / f"{name}.exr", "-o", tmp_path / f"{name}.ply",
                 "--max-error", "0"]) == 0
  mesh_f, mesh_l = (trimesh.load(tmp_path / f"{n}.ply", process=False) for n in "fl")
  np.testing.assert_array_equal(mesh_f.faces, mesh_l.faces)
  np.testing.assert_allclose(mesh_f.vertices, mesh_l.vertices, atol=3e-5)


def test_npy_in_fractions_needs_units_fraction_and_says_so(tmp_path, capsys):
  height = _relief((10, 12)).astype(np.float32)
  formats.write_height(tmp_path / "h.npy", height, units="fraction")
  assert _run(["mesh", tmp_path / "h.npy", "-o", tmp_path / "flat.stl", "--base", "1"]) == 0
  assert "pass --units fraction" in capsys.readouterr().err
  assert _run(["mesh", tmp_path / "h.npy", "-o", tmp_path / "m.ply", "--units", "fraction",
               "--max-error", "0", "-q"]) == 0
  assert capsys.readouterr().err == ""  # no warning (and -q: no report line)
  top = trimesh.load(tmp_path / "m.ply", process=False).vertices[:120, 2]
  np.testing.assert_allclose(top, 10.0 + height.ravel(), atol=1e-4)  # base 10 + gray levels


def test_batch_names_a_glob_or_folder_that_gives_nothing(tmp_path, model_dir, capsys):
  _maps(tmp_path / "maps", 1)
  (tmp_path / "empty").mkdir()
  pattern = str(tmp_path / "nothing" / "*.png")
  assert _run(["restore", tmp_path / "maps", tmp_path / "empty", pattern, "-o",
               f"{tmp_path / 'out'}/", "--checkpoint", model_dir, "-q"]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err[0] == f"gdc: error: {tmp_path / 'empty'}: folder has no image file ({', '.join(input_policy.INPUT_EXTENSIONS)})"
  assert err[1] == f"gdc: error: {pattern}: no file matches this pattern"
  assert err[2].startswith("gdc: restored 1 of 3 into ")
  assert _listing(tmp_path / "out") == ["map0.png"]


# ----------------------------------------------------------------------------
# Issue 25, sections 7 and 9: paths are paths, one input into a folder, 12-bit JPEG, SIGKILL,
# a model.json edited to another architecture


def test_checkpoint_is_always_a_path_and_model_names_shipped_weights(tmp_path, gray_png,
                                                                     model_dir, monkeypatch,
                                                                     capsys):
  src, _ = gray_png
  monkeypatch.chdir(tmp_path)
  shutil.copytree(model_dir, tmp_path / "default")  # a training folder named like shipped weights
  for name, argv in (("folder.exr", ["--checkpoint", "default"]),
                     ("by_path.exr", ["--checkpoint", model_dir]),
                     ("shipped.exr", ["--model", "default"])):
    assert _run(["restore", src, "-o", tmp_path / name, "-q", *argv]) == 0
  folder, by_path, shipped = (formats.read_height(tmp_path / n)
                              for n in ("folder.exr", "by_path.exr", "shipped.exr"))
  np.testing.assert_array_equal(folder, by_path)  # ./default, not the shipped weights
  assert not np.allclose(folder, shipped)
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--checkpoint", "jpeg"]) == 1
  assert capsys.readouterr().err.strip().splitlines() == [
      "gdc: error: jpeg: no such model directory or training workdir (--checkpoint takes a "
      "folder; --model jpeg picks the shipped weights)"]
  assert _listing(tmp_path) == before


def test_one_input_into_a_folder_names_its_mesh_and_preview_by_format(tmp_path, gray_png,
                                                                      model_dir, capsys):
  src, _ = gray_png
  assert _run(["restore", src, "-o", f"{tmp_path / 'out'}/", "--mesh", "stl", "--preview", "png",
               "--checkpoint", model_dir, "-q"]) == 0
  assert _listing(tmp_path / "out") == ["in.png", "in.stl", "in_preview.png"]
  assert trimesh.load(tmp_path / "out" / "in.stl").is_watertight
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "h.png", "--mesh", "stl",
               "--checkpoint", model_dir]) == 1
  assert capsys.readouterr().err.strip().splitlines() == [
      f"gdc: error: stl: --mesh takes a file name with -o FILE (such as {tmp_path / 'h.stl'}); "
      "a format alone names OUTDIR/<stem>.stl with -o OUTDIR/"]
  assert _listing(tmp_path) == before


def test_12bit_jpeg_is_named_as_such_by_the_command(tmp_path, model_dir, capsys):
  src = tmp_path / "deep.jpg"
  Image.new("L", (16, 16)).save(src, format="JPEG")
  data = bytearray(src.read_bytes())
  data[data.index(b"\xff\xc0") + 4] = 12
  src.write_bytes(bytes(data))
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "o.png", "--checkpoint", model_dir]) == 1
  assert capsys.readouterr().err.strip().splitlines() == [
      f"gdc: error: {src}: 12-bit JPEG is not supported (only 8-bit JPEG); save it as a 16-bit "
      "PNG or TIFF"]
  assert _listing(tmp_path) == before


def test_a_sigkilled_runs_temporary_is_gone_after_an_immediate_rerun(tmp_path, gray_png,
                                                                     model_dir):
  src, _ = gray_png
  out = tmp_path / "o.png"
  code = ("import os, signal, sys\nfrom gdc_jax.files import atomic\n"
          "with atomic.atomic_output(sys.argv[1]) as tmp:\n"
          "  tmp.write_bytes(b'half')\n  os.kill(os.getpid(), signal.SIGKILL)\n")
  assert subprocess.run([sys.executable, "-c", code, str(out)]).returncode == -signal.SIGKILL
  assert len(_hidden(tmp_path)) == 1 and _hidden(tmp_path)[0].endswith(".tmp.png")
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "-q"]) == 0
  assert _listing(tmp_path) == ["in.png", "o.png"]


def test_model_json_switched_to_another_architecture_is_refused(tmp_path, gray_png, model_dir,
                                                                capsys):
  src, _ = gray_png
  bad = tmp_path / "edited"
  shutil.copytree(model_dir, bad)
  record = json.loads((bad / "model.json").read_text())
  record["model"].update(architecture="dilated", dilations=[1, 2])  # same shapes as gdcnet
  (bad / "model.json").write_text(json.dumps(record))
  before = _listing(tmp_path)
  assert _run(["restore", src, "-o", tmp_path / "o.exr", "--checkpoint", bad]) == 1
  assert capsys.readouterr().err.strip().splitlines() == [
      f"gdc: error: {bad / 'model.json'}: fields do not match the architecture params/ was saved "
      "with: model.architecture 'dilated' (saved: 'gdcnet'); model.dilations [1, 2] (saved: []) "
      "(model.json edited after saving? put the saved values back)"]
  assert _listing(tmp_path) == before


# ----------------------------------------------------------------------------
# The pixel limit of the height commands (mesh, shade, displace), from the header


def _height_file(path: Path, shape=(30, 40)) -> Path:
  height = (np.arange(np.prod(shape), dtype=np.float32).reshape(shape) % 200) + 20
  if path.suffix == ".png":
    formats.write_png(path, (height * formats.LEVELS_PER_16BIT).astype(np.uint16))
  else:
    formats.write_height(path, height, units="levels")
  return path


def _uv_quad(path: Path) -> Path:
  vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
  formats.write_obj_with_uv(path, vertices, np.array([[0, 1, 2], [0, 2, 3]]), vertices[:, :2])
  return path


@pytest.mark.parametrize("ext", [".exr", ".npy", ".tif", ".png"])
@pytest.mark.parametrize("command", ["mesh", "shade", "displace"])
def test_height_commands_refuse_maps_above_max_pixels_before_decoding(tmp_path, capsys,
                                                                      monkeypatch, command, ext):
  height = _height_file(tmp_path / f"h{ext}")  # 40 x 30 = 1200 pixels
  base = [_uv_quad(tmp_path / "quad.obj")] if command == "displace" else []
  out = tmp_path / ("p.png" if command == "shade" else "m.obj")
  before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
  decoded = []
  read_height = formats.read_height
  monkeypatch.setattr(formats, "read_height",
                      lambda *a, **k: decoded.append(a) or read_height(*a, **k))
  assert _run([command, *base, height, "-o", out, "--max-pixels", "1000"]) == 1
  assert capsys.readouterr().err.splitlines() == [
      f"gdc: error: {height}: height map of 40x30 = 1200 pixels exceeds --max-pixels 1000 "
      "(raise it if the file is trusted)"]
  assert decoded == [] and {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
  assert _run([command, *base, height, "-o", out, "--max-pixels", "1200"]) == 0
  assert out.is_file() and len(decoded) == 1


def test_height_headers_claiming_a_huge_map_are_refused_unread(tmp_path, capsys):
  bomb = tmp_path / "bomb.npy"  # 128 bytes that claim 8000² float32 (256 MB)
  with open(bomb, "wb") as f:
    np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False,
                                             "shape": (8000, 8000)})
  stack = tmp_path / "stack.tif"
  tifffile.imwrite(stack, np.zeros((3, 20, 20), np.float32), photometric="minisblack")
  before = _listing(tmp_path)
  assert _run(["shade", bomb, "-o", tmp_path / "p.png"]) == 1
  assert _run(["mesh", stack, "-o", tmp_path / "m.stl", "--max-pixels", "1000"]) == 1
  assert capsys.readouterr().err.splitlines() == [
      f"gdc: error: {bomb}: height map of 8000x8000 = 64000000 pixels exceeds --max-pixels "
      f"{input_policy.DEFAULT_MAX_PIXELS} (raise it if the file is trusted)",
      f"gdc: error: {stack}: height map of shape (3, 20, 20) = 1200 values exceeds --max-pixels "
      "1000 (raise it if the file is trusted)"]
  assert _listing(tmp_path) == before
  with pytest.raises(SystemExit) as exit_info:
    _run(["mesh", stack, "-o", tmp_path / "m.stl", "--max-pixels", "0"])
  assert exit_info.value.code == 2 and "argument --max-pixels" in capsys.readouterr().err
  assert _listing(tmp_path) == before


# ----------------------------------------------------------------------------
# What gdc says: one line per output, -q, progress bars only on a terminal


class _Terminal(io.StringIO):
  """A stderr that says it is a terminal (tqdm then draws its bars into it)."""

  def isatty(self):
    return True


def _lines(text):
  """The lines a terminal or a log shows: split at newlines and carriage returns."""
  return [line for line in re.split(r"[\r\n]", text) if line.strip()]


def test_restore_reports_each_output_on_one_line(tmp_path, gray_png, model_dir, capsys):
  src, gray = gray_png
  out, mesh, preview = tmp_path / "h.exr", tmp_path / "relief.stl", tmp_path / "p.png"
  assert _run(["restore", src, "-o", out, "--checkpoint", model_dir, "--mesh", mesh,
               "--z-scale", "0.5", "--base", "4", "--pixel-size", "0.1", "--preview", preview]) == 0
  lines = capsys.readouterr().err.splitlines()
  assert len(lines) == 3
  assert re.fullmatch(rf"gdc: wrote {re.escape(str(out))} \(56×40, 8-bit → float32 EXR, "
                      rf"model {re.escape(str(model_dir))}, \d+\.\d s\)", lines[0]), lines[0]
  solid = trimesh.load(mesh, process=False)
  x, y, z = np.ptp(solid.vertices, axis=0)  # z: the floor at 0 to --base + --z-scale · max
  assert (round(x, 2), round(y, 2)) == (5.5, 3.9) and z > 4 + 0.5 * (gray.max() - 1)
  assert lines[1].startswith(f"gdc: wrote {mesh} (closed solid, 5.5 × 3.9 × {z:.4g} mesh units "
                             f"(x × y × z), {len(solid.faces):,} triangles, ")
  assert re.fullmatch(rf"gdc: wrote {re.escape(str(preview))} \(lit before / after, 120×\d+, "
                      r"\d+\.\d s\)", lines[2]), lines[2]


def test_quiet_restore_says_nothing_on_success(tmp_path, gray_png, model_dir, capsys):
  src, _ = gray_png
  assert _run(["restore", src, "-o", tmp_path / "h.png", "--checkpoint", model_dir, "-q"]) == 0
  assert _run(["mesh", tmp_path / "h.png", "-o", tmp_path / "m.stl", "-q"]) == 0
  assert _run(["shade", tmp_path / "h.png", "-o", tmp_path / "lit.png", "--quiet"]) == 0
  assert capsys.readouterr().err == ""
  assert _run(["shade", tmp_path / "h.png", "-o", tmp_path / "lit2.png"]) == 0
  assert re.fullmatch(rf"gdc: wrote {re.escape(str(tmp_path / 'lit2.png'))} \(lit rendering, "
                      r"56×40, \d+\.\d s\)\n", capsys.readouterr().err)


def _batch_inputs(tmp_path):
  folder = tmp_path / "in"
  folder.mkdir()
  for k in range(3):
    Image.fromarray(_relief((40, 56), seed=k)).save(folder / f"a{k}.png")
  (folder / "bad.png").write_bytes(b"not a png")
  return folder


def test_a_batch_in_a_log_has_no_progress_bar_and_a_line_per_output(tmp_path, model_dir, capsys):
  folder = _batch_inputs(tmp_path)
  assert _run(["restore", folder, "-o", f"{tmp_path / 'out'}/", "--checkpoint", model_dir]) == 1
  err = capsys.readouterr().err
  assert "\r" not in err and "%|" not in err  # stderr is not a terminal here: no bar
  lines = err.splitlines()
  assert [line.split(" ")[1] for line in lines] == ["error:", "wrote", "wrote", "wrote",
                                                    "restored"]
  assert lines[0].startswith(f"gdc: error: {folder / 'bad.png'}: ")


def test_a_batch_on_a_terminal_draws_a_bar_and_keeps_each_line_whole(tmp_path, model_dir,
                                                                     monkeypatch):
  folder = _batch_inputs(tmp_path)
  terminal = _Terminal()
  monkeypatch.setattr(sys, "stderr", terminal)
  assert _run(["restore", folder, "-o", f"{tmp_path / 'out'}/", "--checkpoint", model_dir]) == 1
  shown = terminal.getvalue()
  assert "restore:" in shown and "\r" in shown  # the bar, redrawn in place
  messages = [line for line in _lines(shown) if "gdc:" in line]
  assert len(messages) == 5
  assert all(line.startswith("gdc: ") for line in messages), messages  # never after a bar


def test_version_prints_the_package_version(capsys):
  with pytest.raises(SystemExit) as exit_info:
    cli.main(["--version"])
  assert exit_info.value.code == 0
  assert re.fullmatch(r"gdc \d+\.\d+\.\d+\S* \(gdc_jax\)\n", capsys.readouterr().out)


def test_12bit_input_gets_one_account_of_what_is_done(tmp_path, capsys):
  levels = _relief((40, 56)).astype(np.uint16) * 16 + np.arange(56, dtype=np.uint16) % 16
  src = tmp_path / "in12.png"
  Image.fromarray(levels * 16).save(src)  # 12-bit levels in a 16-bit PNG
  assert _run(["restore", src, "-o", tmp_path / "out.png"]) == 0  # --model auto: written through
  err = capsys.readouterr().err
  assert "restoring" not in err and "read as 12-bit levels" in err
  assert "not restored, written through at full precision: 12-bit data" in err
  assert err.splitlines()[-1].startswith(f"gdc: wrote {tmp_path / 'out.png'} (56×40, 12-bit → "
                                         "16-bit PNG, written through (not restored), ")


def test_mesh_help_says_how_z_relates_to_the_pixel_size(capsys):
  with pytest.raises(SystemExit):
    cli.main(["mesh", "--help"])
  text = " ".join(capsys.readouterr().out.split())
  assert "z of a solid is --base + --z-scale x gray level" in text
  assert "x and y only" in text and "scale --z-scale and --base by the same factor" in text


@pytest.mark.parametrize("module, name", [
    ("files.formats", "HEIGHT_UNITS"), ("apps.height_commands", "MAX_SUBDIVIDE"),
    ("files.input_policy", "DEFAULT_MAX_PIXELS"), ("surfaces.relief", "DEFAULT_Z_SCALE"),
    ("surfaces.relief", "DEFAULT_BASE"), ("surfaces.relief", "DEFAULT_PIXEL_SIZE"),
    ("surfaces.relief", "DEFAULT_MAX_ERROR_LEVELS"), ("surfaces.shading", "DEFAULT_AZIMUTH_DEG"),
    ("surfaces.shading", "DEFAULT_ELEVATION_DEG"),
    ("restoration.inference", "DEFAULT_BATCH_SIZE")])
def test_constants_the_parser_reads_unimported_match_their_modules(module, name):
  """The parser reads these from the source (flags.library_constant): they must agree."""
  imported = getattr(importlib.import_module(f"gdc_jax.{module}"), name)
  assert flags.library_constant(module, name) == imported


def test_every_library_default_of_the_parser_is_checked():
  parser = cli.build_parser()
  defaults = {(a.default.module, a.default.name) for p in _subparsers(parser)
              for a in p._actions if isinstance(a.default, flags.LibraryDefault)}  # pylint: disable=protected-access
  assert defaults <= {(m, n) for m, n in [
      ("files.input_policy", "DEFAULT_MAX_PIXELS"), ("surfaces.relief", "DEFAULT_Z_SCALE"),
      ("surfaces.relief", "DEFAULT_BASE"), ("surfaces.relief", "DEFAULT_PIXEL_SIZE"),
      ("surfaces.shading", "DEFAULT_AZIMUTH_DEG"), ("surfaces.shading", "DEFAULT_ELEVATION_DEG"),
      ("restoration.inference", "DEFAULT_BATCH_SIZE")]}
  with pytest.raises(LookupError, match="not a one-line literal"):
    flags.library_constant("surfaces.shading", "MAX_SLOPE")  # computed, not a literal


def _subparsers(parser):
  action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # pylint: disable=protected-access
  return action.choices.values()
