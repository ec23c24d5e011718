"""File formats: round trips, atomic writes, clear errors."""

import numpy as np
import pytest

from gdc_jax import io


@pytest.mark.parametrize("ext", [".exr", ".tif", ".npy", ".png"])
def test_height_round_trip(tmp_path, ext):
  rng = np.random.default_rng(0)
  height = rng.uniform(0, 255, (9, 13)).astype(np.float32)
  path = tmp_path / f"h{ext}"
  io.write_height(path, height)
  back = io.read_height(path)
  assert back.shape == height.shape and back.dtype == np.float32
  tol = 0.5 / io.PNG16_PER_GRAY_LEVEL + 1e-6 if ext == ".png" else 0.0
  np.testing.assert_allclose(back, height, atol=tol)
  assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_png16_maps_levels_exactly(tmp_path):
  levels = np.arange(256, dtype=np.float32).reshape(16, 16)
  io.write_height(tmp_path / "h.png", levels)
  raw = io.read_raster(tmp_path / "h.png")
  assert raw.dtype == np.uint16
  np.testing.assert_array_equal(raw, levels.astype(np.uint16) * 257)


def test_png8_and_rgb_exr(tmp_path):
  img = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
  io.write_png(tmp_path / "a.png", img)
  np.testing.assert_array_equal(io.read_raster(tmp_path / "a.png"), img)
  rgb = np.random.default_rng(1).random((3, 5, 3)).astype(np.float32)
  io.write_exr(tmp_path / "a.exr", rgb)
  np.testing.assert_array_equal(io.read_exr(tmp_path / "a.exr"), rgb)


def test_atomic_output_leaves_nothing_on_failure(tmp_path):
  target = tmp_path / "out.npy"
  with pytest.raises(RuntimeError):
    with io.atomic_output(target) as tmp:
      tmp.write_bytes(b"partial")
      raise RuntimeError("killed")
  assert list(tmp_path.iterdir()) == []


def test_errors_name_the_file(tmp_path):
  bad = tmp_path / "bad.exr"
  bad.write_bytes(b"not an exr")
  with pytest.raises(io.FormatError, match="bad.exr"):
    io.read_height(bad)
  (tmp_path / "x.jpg").write_bytes(b"")
  with pytest.raises(io.FormatError, match="unsupported height format"):
    io.read_height(tmp_path / "x.jpg")
  with pytest.raises(io.FormatError, match="does not exist"):
    io.write_height(tmp_path / "missing" / "h.exr", np.zeros((2, 2)))
  with pytest.raises(io.FormatError, match="unsupported output format"):
    io.write_height(tmp_path / "h.jpg", np.zeros((2, 2)))
  trunc = tmp_path / "t.png"
  io.write_png(trunc, np.zeros((32, 32), np.uint8))
  trunc.write_bytes(trunc.read_bytes()[:40])
  with pytest.raises(io.FormatError, match="t.png"):
    io.read_raster(trunc)


def test_pixel_limit_and_zero_size(tmp_path):
  io.write_png(tmp_path / "big.png", np.zeros((20, 30), np.uint8))
  with pytest.raises(io.FormatError, match="exceeds the limit"):
    io.read_raster(tmp_path / "big.png", max_pixels=100)
  np.save(tmp_path / "empty.npy", np.zeros((0, 4), np.float32))
  with pytest.raises(io.FormatError, match="zero-size"):
    io.read_height(tmp_path / "empty.npy")


def test_json_and_mesh_round_trip(tmp_path):
  io.write_json(tmp_path / "r.json", {"b": 1, "a": [1, 2]})
  assert io.read_json(tmp_path / "r.json") == {"a": [1, 2], "b": 1}
  (tmp_path / "broken.json").write_text("{")
  with pytest.raises(io.FormatError, match="invalid JSON"):
    io.read_json(tmp_path / "broken.json")
  vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
  faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
  for ext in (".stl", ".ply", ".obj"):
    io.write_mesh(tmp_path / f"m{ext}", vertices, faces)
    mesh = io.read_mesh(tmp_path / f"m{ext}")
    assert len(mesh.faces) == 4
  (tmp_path / "empty.off").write_text("OFF\n0 0 0\n")
  with pytest.raises(io.FormatError, match="empty.off"):
    io.read_mesh(tmp_path / "empty.off")
