"""File formats: round trips, atomic writes, clear errors."""

import errno
import os
import time
from pathlib import Path

import numpy as np
import pytest
import tifffile
from PIL import Image

from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.files import input_policy


@pytest.mark.parametrize("ext", [".exr", ".tif", ".npy", ".png"])
def test_height_round_trip(tmp_path, ext):
  rng = np.random.default_rng(0)
  height = rng.uniform(0, 255, (9, 13)).astype(np.float32)
  path = tmp_path / f"h{ext}"
  formats.write_height(path, height)
  back = formats.read_height(path)
  assert back.shape == height.shape and back.dtype == np.float32
  tol = 0.5 / formats.LEVELS_PER_16BIT + 1e-6 if ext == ".png" else 0.0
  np.testing.assert_allclose(back, height, atol=tol)
  assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_png16_maps_levels_exactly(tmp_path):
  levels = np.arange(256, dtype=np.float32).reshape(16, 16)
  formats.write_height(tmp_path / "h.png", levels)
  raw = pictures.read_raster(tmp_path / "h.png")
  assert raw.dtype == np.uint16
  np.testing.assert_array_equal(raw, levels.astype(np.uint16) * 257)


def test_png8_and_rgb_exr(tmp_path):
  img = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
  formats.write_png(tmp_path / "a.png", img)
  np.testing.assert_array_equal(pictures.read_raster(tmp_path / "a.png"), img)
  rgb = np.random.default_rng(1).random((3, 5, 3)).astype(np.float32)
  formats.write_exr(tmp_path / "a.exr", rgb)
  np.testing.assert_array_equal(formats.read_exr(tmp_path / "a.exr"), rgb)


def test_atomic_output_leaves_nothing_on_failure(tmp_path):
  target = tmp_path / "out.npy"
  with pytest.raises(RuntimeError):
    with atomic.atomic_output(target) as tmp:
      tmp.write_bytes(b"partial")
      raise RuntimeError("killed")
  assert list(tmp_path.iterdir()) == []


def test_errors_name_the_file(tmp_path):
  bad = tmp_path / "bad.exr"
  bad.write_bytes(b"not an exr")
  with pytest.raises(atomic.FormatError, match="bad.exr"):
    formats.read_height(bad)
  (tmp_path / "x.jpg").write_bytes(b"")
  with pytest.raises(atomic.FormatError, match="unsupported height format"):
    formats.read_height(tmp_path / "x.jpg")
  with pytest.raises(atomic.FormatError, match="does not exist"):
    formats.write_height(tmp_path / "missing" / "h.exr", np.zeros((2, 2)))
  with pytest.raises(atomic.FormatError, match="unsupported output format"):
    formats.write_height(tmp_path / "h.jpg", np.zeros((2, 2)))
  trunc = tmp_path / "t.png"
  formats.write_png(trunc, np.zeros((32, 32), np.uint8))
  trunc.write_bytes(trunc.read_bytes()[:40])
  with pytest.raises(atomic.FormatError, match="t.png"):
    pictures.read_raster(trunc)


def test_pixel_limit_and_zero_size(tmp_path):
  formats.write_png(tmp_path / "big.png", np.zeros((20, 30), np.uint8))
  with pytest.raises(atomic.FormatError, match="exceeds the limit"):
    pictures.read_raster(tmp_path / "big.png", max_pixels=100)
  np.save(tmp_path / "empty.npy", np.zeros((0, 4), np.float32))
  with pytest.raises(atomic.FormatError, match="zero-size"):
    formats.read_height(tmp_path / "empty.npy")


def test_json_and_mesh_round_trip(tmp_path):
  formats.write_json(tmp_path / "r.json", {"b": 1, "a": [1, 2]})
  assert formats.read_json(tmp_path / "r.json") == {"a": [1, 2], "b": 1}
  (tmp_path / "broken.json").write_text("{")
  with pytest.raises(atomic.FormatError, match="invalid JSON"):
    formats.read_json(tmp_path / "broken.json")
  vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
  faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
  for ext in (".stl", ".ply", ".obj"):
    formats.write_mesh(tmp_path / f"m{ext}", vertices, faces)
    mesh = formats.read_mesh(tmp_path / f"m{ext}")
    assert len(mesh.faces) == 4
  (tmp_path / "empty.off").write_text("OFF\n0 0 0\n")
  with pytest.raises(atomic.FormatError, match="empty.off"):
    formats.read_mesh(tmp_path / "empty.off")


# ----------------------------------------------------------------------------
# Atomic sets of outputs, atomic folders, leftovers


def test_atomic_outputs_commit_together_or_not_at_all(tmp_path):
  a, b = tmp_path / "a.txt", tmp_path / "b.txt"
  a.write_text("old a")
  with pytest.raises(RuntimeError):
    with atomic.atomic_outputs([a, b]) as (ta, tb):
      ta.write_text("new a")
      raise RuntimeError("the second output failed")
  assert a.read_text() == "old a" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
  with atomic.atomic_outputs([a, b]) as (ta, tb):
    ta.write_text("new a")
    tb.write_text("new b")
  assert (a.read_text(), b.read_text()) == ("new a", "new b")
  assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_a_failed_rename_undoes_the_renames_before_it(tmp_path, monkeypatch):
  a, b = tmp_path / "a.txt", tmp_path / "b.txt"
  a.write_text("old a")
  b.write_text("old b")
  real_replace = os.replace
  def replace(src, dst):
    if Path(dst) == b:
      raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(src))
    real_replace(src, dst)
  monkeypatch.setattr(atomic.os, "replace", replace)
  with pytest.raises(OSError):
    with atomic.atomic_outputs([a, b]) as (ta, tb):
      ta.write_text("new a")
      tb.write_text("new b")
  assert (a.read_text(), b.read_text()) == ("old a", "old b")
  assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_writers_into_a_reserved_temporary_write_in_place(tmp_path):
  out = tmp_path / "h.exr"
  with atomic.atomic_outputs([out]) as (tmp,):
    formats.write_height(tmp, np.ones((3, 4), np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == [tmp.name]  # no nested temporary
  np.testing.assert_array_equal(formats.read_height(out), np.ones((3, 4)))


def test_oserrors_name_the_final_file(tmp_path, monkeypatch):
  def full(f, *a, **k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
  monkeypatch.setattr(np, "save", full)
  with pytest.raises(OSError) as info:
    formats.write_height(tmp_path / "h.npy", np.zeros((2, 2)))
  assert info.value.errno == errno.ENOSPC and info.value.filename == str(tmp_path / "h.npy")
  assert list(tmp_path.iterdir()) == []


def test_atomic_directory_replaces_or_keeps_the_old_folder(tmp_path):
  target = tmp_path / "model"
  target.mkdir()
  (target / "old.txt").write_text("old")
  with pytest.raises(RuntimeError):
    with atomic.atomic_directory(target) as staging:
      (staging / "new.txt").write_text("new")
      raise RuntimeError("killed")
  assert [p.name for p in target.iterdir()] == ["old.txt"]
  with atomic.atomic_directory(target) as staging:
    (staging / "new.txt").write_text("new")
  assert [p.name for p in target.iterdir()] == ["new.txt"]
  with atomic.atomic_directory(target, merge=True) as staging:
    (staging / "more.txt").write_text("more")
    (staging / "new.txt").write_text("newer")
  assert sorted(p.name for p in target.iterdir()) == ["more.txt", "new.txt"]
  assert (target / "new.txt").read_text() == "newer"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_stale_temporaries_only_old_and_only_ours(tmp_path):
  out = tmp_path / "out.png"
  names = [".out.abcd1234.tmp.png", ".out.abcd1234.old.png",  # ours
           ".out.zz_99aab.tmp", ".out.abcd1234.tmp.exr", ".other.abcd1234.tmp.png",
           ".out.short.tmp.png"]  # not ours
  for name in names:
    (tmp_path / name).write_bytes(b"x")
    os.utime(tmp_path / name, (time.time() - 3600,) * 2)
  (tmp_path / ".out.png.k3y7_8ab.tmp").mkdir()  # an atomic_directory staging folder
  os.utime(tmp_path / ".out.png.k3y7_8ab.tmp", (time.time() - 3600,) * 2)
  (tmp_path / ".out.fresh123.tmp.png").write_bytes(b"a concurrent run's")
  removed = sorted(p.name for p in atomic.remove_stale_temporaries(out))
  assert removed == [".out.abcd1234.old.png", ".out.abcd1234.tmp.png", ".out.png.k3y7_8ab.tmp"]


# ----------------------------------------------------------------------------
# The input policy (input_policy.read_gray_input and its parts)


def test_input_file_checks_say_what_is_wrong(tmp_path):
  (tmp_path / "d.png").mkdir()
  with pytest.raises(atomic.FormatError, match="is a directory"):
    input_policy.read_gray_input(tmp_path / "d.png")
  with pytest.raises(atomic.FormatError, match="no such file"):
    input_policy.read_gray_input(tmp_path / "missing.png")
  (tmp_path / "x.txt").write_text("hi")
  with pytest.raises(atomic.FormatError, match="unsupported input format"):
    input_policy.read_gray_input(tmp_path / "x.txt")


def test_multi_frame_files_give_every_frame(tmp_path):
  frames = [np.full((6, 7), 40 * k, np.uint8) for k in range(3)]
  tifffile.imwrite(tmp_path / "s.tif", np.stack(frames), photometric="minisblack")
  pil = [Image.fromarray(f) for f in frames]
  pil[0].save(tmp_path / "a.png", save_all=True, append_images=pil[1:])
  pil[0].save(tmp_path / "a.gif", save_all=True, append_images=pil[1:])
  for name, fmt in (("s.tif", "TIFF"), ("a.png", "PNG"), ("a.gif", "GIF")):
    read, got_fmt = input_policy.read_input_frames(tmp_path / name)
    assert got_fmt == fmt and len(read) == 3
    np.testing.assert_array_equal(np.stack(read), np.stack(frames))  # gray GIF frames stay gray


def test_planar_tiff_has_samples_last(tmp_path):
  rgb = np.random.default_rng(0).integers(0, 256, (3, 8, 9), np.uint8)
  tifffile.imwrite(tmp_path / "p.tif", rgb, photometric="rgb", planarconfig="separate")
  (frame,), _ = input_policy.read_input_frames(tmp_path / "p.tif")
  np.testing.assert_array_equal(frame, np.moveaxis(rgb, 0, -1))


def test_interpret_image_policy_and_messages():
  notes = []
  gray = input_policy.interpret_image("g", np.stack([np.full((4, 4), 7, np.uint8)] * 3, -1), warn=notes.append)
  assert gray.levels.dtype == np.uint8 and not gray.passthrough and "equal channels" in notes[-1]
  wide = input_policy.interpret_image("w", np.array([[-3.0, 300.0], [1.0, 2.0]], np.float32), warn=notes.append)
  assert wide.passthrough and "outside the 8-bit range" in notes[-1]
  assert "above 8-bit precision" not in notes[-1]
  forced = input_policy.interpret_image("w", np.array([[-3.0, 300.0]], np.float32), force=True,
                              warn=notes.append)
  np.testing.assert_array_equal(forced.levels, [[0, 255]])
  with pytest.raises(input_policy.InputError, match="color image"):
    input_policy.interpret_image("c", np.arange(12, dtype=np.uint8).reshape(2, 2, 3))
  with pytest.raises(input_policy.InputError, match="NaN or Inf"):
    input_policy.interpret_image("n", np.array([[np.nan, 1.0]], np.float32))


def test_jpeg_is_marked_by_decoded_format(tmp_path):
  gray = np.random.default_rng(0).integers(0, 256, (16, 16), np.uint8)
  Image.fromarray(gray).save(tmp_path / "png.jpg", format="PNG")
  Image.fromarray(gray).save(tmp_path / "jpeg.png", format="JPEG")
  notes = []
  (png,) = input_policy.read_gray_input(tmp_path / "png.jpg", warn=notes.append)
  (jpeg,) = input_policy.read_gray_input(tmp_path / "jpeg.png", warn=notes.append)
  assert notes == [] and not png.jpeg and jpeg.jpeg and jpeg.bits == 8
  with pytest.raises(input_policy.InputError, match="bits=10 does not apply to a JPEG"):
    input_policy.read_gray_input(tmp_path / "jpeg.png", bits=10)
  assert input_policy.read_gray_input(tmp_path / "jpeg.png", bits=8)[0].jpeg


def _patched_jpeg(tmp_path, name, precision=None, mode="L"):
  """A JPEG whose frame header says `precision` bits (Pillow writes 8 only)."""
  Image.new(mode, (8, 8)).save(tmp_path / name, format="JPEG")
  data = bytearray((tmp_path / name).read_bytes())
  if precision is not None:
    sof = data.index(b"\xff\xc0")
    data[sof + 4] = precision
  (tmp_path / name).write_bytes(bytes(data))
  return tmp_path / name


def test_12bit_and_cmyk_jpeg_are_refused_by_name(tmp_path):
  with pytest.raises(input_policy.InputError, match="12-bit JPEG is not supported"):
    input_policy.read_gray_input(_patched_jpeg(tmp_path, "deep.jpg", precision=12))
  with pytest.raises(input_policy.InputError, match="CMYK JPEG"):
    input_policy.read_gray_input(_patched_jpeg(tmp_path, "cmyk.jpg", mode="CMYK"))


def test_pixel_limit_without_touching_pillows(tmp_path, monkeypatch, recwarn):
  monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 10)
  formats.write_png(tmp_path / "p.png", np.zeros((10, 12), np.uint8))
  (g,) = input_policy.read_gray_input(tmp_path / "p.png", max_pixels=1000)  # over Pillow's 2 x 10
  assert g.levels.shape == (10, 12) and Image.MAX_IMAGE_PIXELS == 10
  with pytest.raises(input_policy.InputError, match="exceeds max_pixels 100"):
    input_policy.read_gray_input(tmp_path / "p.png", max_pixels=100)
  assert not [w for w in recwarn if issubclass(w.category, Image.DecompressionBombWarning)]


# ----------------------------------------------------------------------------
# Units of float heights (fraction of full scale, or gray levels)


@pytest.mark.parametrize("ext", [".exr", ".tif"])
def test_fraction_units_are_recorded_and_read_back_as_levels(tmp_path, ext):
  import OpenEXR  # pylint: disable=g-import-not-at-top

  height = np.random.default_rng(2).uniform(0, 255, (6, 7)).astype(np.float32)
  path = tmp_path / f"h{ext}"
  formats.write_height(path, height, units="fraction")
  if ext == ".exr":
    with OpenEXR.File(str(path)) as f:
      raw, header = f.channels()["Y"].pixels, dict(f.header())
  else:
    with tifffile.TiffFile(path) as tif:
      raw, header = tif.asarray(), tif.shaped_metadata[0]
  np.testing.assert_allclose(raw, height / 255.0, rtol=1e-6)
  assert raw.min() >= 0 and raw.max() <= 1
  assert header[formats.UNITS_KEY] == "fraction" and header[formats.FULL_SCALE_KEY] == 255.0
  assert formats.height_record(path) == ("fraction", 255.0)
  np.testing.assert_allclose(formats.read_height(path), height, rtol=1e-6)
  with pytest.raises(atomic.FormatError, match="records gdc_units 'fraction'"):
    formats.read_height(path, units="levels")
  formats.write_height(path, height)  # the library's default: gray levels, recorded as such
  assert formats.height_record(path) == ("levels", 255.0)
  np.testing.assert_array_equal(formats.read_height(path), height)


def test_npy_and_foreign_files_have_no_record_and_take_the_callers_units(tmp_path):
  height = np.full((3, 4), 51.0, np.float32)
  formats.write_height(tmp_path / "h.npy", height, units="fraction")
  np.testing.assert_allclose(np.load(tmp_path / "h.npy"), 0.2, rtol=1e-6)
  assert formats.height_record(tmp_path / "h.npy") is None
  np.testing.assert_allclose(formats.read_height(tmp_path / "h.npy", units="fraction"), height, rtol=1e-6)
  tifffile.imwrite(tmp_path / "other.tif", np.full((3, 4), 0.5, np.float32))
  assert formats.height_record(tmp_path / "other.tif") is None
  np.testing.assert_array_equal(formats.read_height(tmp_path / "other.tif"), 0.5)  # gray levels
  with pytest.raises(ValueError, match="units must be one of"):
    formats.write_height(tmp_path / "h.exr", height, units="metres")
  formats.write_height(tmp_path / "p.png", height, units="fraction")  # 16-bit PNG: gray·257 always
  np.testing.assert_array_equal(pictures.read_raster(tmp_path / "p.png"), 51 * 257)


def test_unknown_recorded_units_are_refused(tmp_path):
  formats.write_exr(tmp_path / "h.exr", np.zeros((2, 2)), attributes={formats.UNITS_KEY: "metres"})
  with pytest.raises(atomic.FormatError, match="unknown gdc_units 'metres'"):
    formats.read_height(tmp_path / "h.exr")


def test_our_own_fraction_tiff_is_read_back_in_gray_levels_as_an_input(tmp_path):
  height = np.random.default_rng(3).uniform(10, 200, (8, 9)).astype(np.float32)
  formats.write_height(tmp_path / "h.tif", height, units="fraction")
  (frame,) = input_policy.read_gray_input(tmp_path / "h.tif", warn=lambda message: None)
  assert frame.passthrough  # above 8-bit precision: written through, in gray levels
  np.testing.assert_allclose(frame.levels, height, rtol=1e-6)


# ----------------------------------------------------------------------------
# Issue 25, section 9: EXIF orientation, 12-bit JPEG headers, long names, killed writers


def _with_orientation(path, array, orientation, **save):
  image = Image.fromarray(array)
  exif = image.getexif()
  exif[pictures.ORIENTATION_TAG] = orientation
  image.save(path, exif=exif.tobytes(), **save)
  return path


@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_is_applied_as_pillow_does(tmp_path, orientation):
  from PIL import ImageOps  # pylint: disable=g-import-not-at-top

  stored = np.arange(12 * 20, dtype=np.uint8).reshape(12, 20)
  path = _with_orientation(tmp_path / "o.png", stored, orientation)
  with Image.open(path) as pil:
    shown = np.asarray(ImageOps.exif_transpose(pil))
  np.testing.assert_array_equal(pictures.read_raster(path), shown)
  (frame,) = pictures.read_frames(path)
  np.testing.assert_array_equal(frame, shown)
  (g,) = input_policy.read_gray_input(path)
  np.testing.assert_array_equal(g.levels, shown)
  assert pictures.image_header(path)[:2] == (12, 20)  # the header: as stored


@pytest.mark.parametrize("orientation", [2, 3, 5, 6, 7, 8])
def test_a_turned_jpeg_keeps_its_dct_projection(tmp_path, orientation):
  """The table is turned with the picture: projecting the shown picture onto it is the shown
  form of projecting the stored one (blocks stay blocks when the sides are multiples of 8)."""
  from gdc_jax.core import jpeg  # pylint: disable=g-import-not-at-top

  stored = (np.add.outer(np.arange(16), 3 * np.arange(24)) % 200).astype(np.uint8)
  path = _with_orientation(tmp_path / "o.jpg", stored, orientation, quality=60)
  plain = _with_orientation(tmp_path / "plain.jpg", stored, 1, quality=60)
  (g,) = input_policy.read_gray_input(path)
  (ref,) = input_policy.read_gray_input(plain)
  assert not np.array_equal(ref.jpeg_table, ref.jpeg_table.T)  # the test can tell them apart
  turn = lambda a: pictures.oriented(a, orientation)  # noqa: E731
  np.testing.assert_array_equal(g.levels, turn(ref.levels))
  guess = np.random.default_rng(0).uniform(-4, 4, ref.levels.shape) + ref.levels
  np.testing.assert_allclose(jpeg.project_coefficients(turn(guess), g.levels, g.jpeg_table),
                             turn(jpeg.project_coefficients(guess, ref.levels, ref.jpeg_table)),
                             atol=1e-3)


def test_a_turn_that_moves_jpeg_blocks_off_the_grid_drops_the_projection(tmp_path):
  stored = (np.add.outer(np.arange(12), 3 * np.arange(24)) % 200).astype(np.uint8)
  path = _with_orientation(tmp_path / "o.jpg", stored, 6)  # 12 rows, reversed by the turn
  notes = []
  (g,) = input_policy.read_gray_input(path, warn=notes.append)
  assert g.levels.shape == (24, 12) and g.jpeg and g.jpeg_table is None
  assert notes == [f"{path}: EXIF orientation 6 turns the JPEG's 8x8 blocks off the picture's "
                   "grid (a side is not a multiple of 8); restoring it without the DCT-cell "
                   "projection"]


def test_12bit_jpeg_header_is_named_by_every_reader(tmp_path):
  path = _patched_jpeg(tmp_path, "deep.jpg", precision=12)
  message = f"{path}: 12-bit JPEG is not supported (only 8-bit JPEG); save it as a 16-bit PNG or TIFF"
  for read in (pictures.image_header, pictures.read_raster, pictures.read_frames):
    with pytest.raises(atomic.FormatError) as info:
      read(path)
    assert str(info.value) == message
  with pytest.raises(atomic.FormatError, match="not a readable image"):
    pictures.image_header(_garbage_png(tmp_path))


def _garbage_png(tmp_path):
  (tmp_path / "garbage.png").write_bytes(b"\x89PNG not really")
  return tmp_path / "garbage.png"


def test_a_249_character_name_is_written_and_a_too_long_one_refused(tmp_path):
  name = "n" * 245 + ".png"
  assert len(name) == 249
  formats.write_png(tmp_path / name, np.zeros((4, 4), np.uint8))
  with atomic.atomic_outputs([tmp_path / name, tmp_path / "b.png"]) as temps:
    assert all(len(t.name) <= 255 for t in temps)
    assert atomic.remove_stale_temporaries(tmp_path / name) == []  # a live writer's: kept
    for temp in temps:
      temp.write_bytes(b"new")
  assert _listing(tmp_path) == sorted(["b.png", name])
  with atomic.atomic_directory(tmp_path / ("d" * 250)) as staging:
    (staging / "f").write_text("x")
  assert (tmp_path / ("d" * 250) / "f").read_text() == "x"
  too_long = tmp_path / ("n" * 252 + ".png")
  with pytest.raises(atomic.FormatError, match=r"file name too long \(256 bytes; the file system "
                                               r"takes at most 255\)"):
    formats.write_png(too_long, np.zeros((4, 4), np.uint8))
  assert _listing(tmp_path) == sorted(["b.png", "d" * 250, name])


def _listing(folder):
  return sorted(p.name for p in Path(folder).iterdir())


def _dead_pid():
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top

  done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                        capture_output=True, text=True, check=True)
  return int(done.stdout)


def test_leftovers_of_a_dead_writer_go_at_once_whatever_their_age(tmp_path):
  out = tmp_path / "out.png"
  dead, alive = _dead_pid(), os.getpid()
  gone = [f".out.{dead}-abcd1234.tmp.png", f".out.{dead}-abcd1234.old.png",
          f".out.png.{dead}-k3y7_8ab.tmp"]
  kept = [f".out.{alive}-abcd1234.tmp.png",  # this process: a live writer
          f".out.{dead}-abcd1234.tmp.exr", f".other.{dead}-abcd1234.tmp.png",  # not ours
          ".out.abcd1234.tmp.png"]  # an older version's name, fresh: kept for 10 minutes
  for name in gone + kept:
    (tmp_path / name).mkdir() if name.endswith(".tmp") else (tmp_path / name).write_bytes(b"x")
  removed = sorted(p.name for p in atomic.remove_stale_temporaries(out))
  assert removed == sorted(gone) and _listing(tmp_path) == sorted(kept)


def test_a_sigkilled_writers_temporary_goes_on_the_next_run(tmp_path):
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top

  out = tmp_path / "out.png"
  out.write_bytes(b"before")
  code = ("import os, signal, sys\nfrom gdc_jax.files import atomic\n"
          "with atomic.atomic_output(sys.argv[1]) as tmp:\n"
          "  tmp.write_bytes(b'half')\n  os.kill(os.getpid(), signal.SIGKILL)\n")
  done = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True)
  assert done.returncode == -9
  (left,) = [name for name in _listing(tmp_path) if name.startswith(".")]
  assert left.startswith(".out.") and left.endswith(".tmp.png")
  assert [p.name for p in atomic.remove_stale_temporaries(out)] == [left]  # at once, not in 10 min
  assert _listing(tmp_path) == ["out.png"] and out.read_bytes() == b"before"
