"""Tests of data_gen: shapes, scenes, mitsuba rendering, the dataset on disk.

Renders are tiny (32–64 px, few samples per pixel) to keep the module fast.
"""

import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data_gen import dataset
from data_gen import render
from data_gen import scene as scene_lib
from data_gen import shapes
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.core import quantize

REPO = Path(__file__).resolve().parents[1]
TINY = dict(num_scenes=3, views=2, resolution=32, spp=4, test_scenes=1)


def _tree(root: Path) -> dict[str, bytes]:
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------
# Shapes and scenes


@pytest.mark.parametrize("family", sorted(shapes.FAMILIES))
def test_procedural_family_is_closed_and_normalized(family):
  source = shapes.ProceduralShapes(families=(family,), mesh_resolution=16)
  spec = source.sample_spec(np.random.default_rng(3))
  shape = source.build(spec)
  assert np.max(np.linalg.norm(shape.vertices, axis=1)) == pytest.approx(1.0)
  np.testing.assert_allclose(np.linalg.norm(shape.normals, axis=1), 1.0, atol=1e-6)
  assert trimesh.Trimesh(shape.vertices, shape.faces, process=True).is_watertight
  assert source.build(spec).vertices.tobytes() == shape.vertices.tobytes()  # deterministic


def test_at_least_eight_families():
  assert len(shapes.FAMILIES) >= 8


def test_scene_is_determined_by_seed():
  source = shapes.ProceduralShapes()
  a = scene_lib.make_scene(source, seed=7, scene_index=3, num_views=4)
  b = scene_lib.make_scene(source, seed=7, scene_index=3, num_views=4)
  c = scene_lib.make_scene(source, seed=8, scene_index=3, num_views=4)
  assert a == b and a != c
  assert 1 <= len(a["objects"]) <= 5 and len(a["views"]) == 4
  for obj in a["objects"]:
    rotation = np.asarray(obj["rotation"])
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_object_counts_cover_one_to_five():
  source = shapes.ProceduralShapes()
  counts = {len(scene_lib.make_scene(source, 0, s, 1)["objects"]) for s in range(60)}
  assert counts == {1, 2, 3, 4, 5}


# ----------------------------------------------------------------------------
# Rendering


def _sphere_render(resolution=64, spp=16, direction=(0.3, -0.5, 0.8)):
  ico = trimesh.creation.icosphere(subdivisions=5)
  shape = shapes.shape_from_arrays(ico.vertices, ico.faces, "sphere")
  posed = render.PosedScene([(shape.vertices, shape.faces, shape.normals)], ["sphere"])
  d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
  up = np.cross(d, [1.0, 0.0, 0.0])
  view = {"direction": d.tolist(), "up": (up / np.linalg.norm(up)).tolist()}
  camera = scene_lib.frame_camera(posed.points, view)
  return render.Renderer(posed).render(camera, resolution, spp, seed=1), camera


def test_rendered_sphere_normals_match_the_analytic_sphere():
  resolution = 64
  image, camera = _sphere_render(resolution)
  half = camera["half_extent"]
  c = ((np.arange(resolution) + 0.5) / resolution * 2 - 1) * half
  u, v = c[None, :] + 0 * c[:, None], c[:, None] + 0 * c[None, :]  # right, down (world units)
  r2 = u**2 + v**2
  analytic = np.stack([u, v, np.sqrt(np.maximum(1 - r2, 0))], -1)
  inside = r2 < 0.9**2
  angle = np.degrees(np.arccos(np.clip(np.sum(analytic * image.normals, -1), -1, 1)))[inside]
  # Tolerance: the icosphere (subdivision 5) with interpolated normals deviates < 0.3°.
  assert angle.mean() < 0.15 and angle.max() < 0.5, (angle.mean(), angle.max())
  # Coverage: the disc of radius 1 (world) in pixels, within 1 %.
  area_px = np.pi * (resolution / (2 * half)) ** 2
  assert image.coverage.sum() == pytest.approx(area_px, rel=0.01)
  assert np.all(image.coverage[~(r2 < 1.05**2)] == 0) and np.all(image.coverage[r2 < 0.95**2] == 1)
  # Depth: the sphere's front point is 1 closer than its centre.
  centre_distance = np.linalg.norm(np.asarray(camera["target"]) - np.asarray(camera["origin"]))
  assert image.depth[resolution // 2, resolution // 2] == pytest.approx(centre_distance - 1, abs=2e-3)


def test_variant_prefers_llvm():
  assert render.select_variant() in render.PREFERRED_VARIANTS


# ----------------------------------------------------------------------------
# The dataset


def test_dataset_files_and_manifest(tmp_path):
  config = dataset.GenConfig.from_preset("defaults", **TINY)
  result = dataset.generate_dataset(config, tmp_path, progress=False)
  manifest = formats.read_json(tmp_path / "manifest.json")
  assert manifest == result["manifest"]
  assert manifest["format"] == "gdc_jax.dataset/1" and manifest["resolution"] == 32
  ids = [s["id"] for s in manifest["samples"]]
  assert ids == sorted(ids) and len(ids) == (3 + 1) * 2
  assert {s["split"] for s in manifest["samples"]} == {"train", "val", "test"}
  for s in manifest["samples"]:
    assert set(s) == {"id", "scene", "view", "split", "height", "gray", "mask", "record"}
    height = formats.read_height(tmp_path / s["height"])
    gray = pictures.read_raster(tmp_path / s["gray"])
    mask = pictures.read_raster(tmp_path / s["mask"])
    record = formats.read_json(tmp_path / s["record"])
    assert height.shape == gray.shape == mask.shape == (32, 32)
    assert gray.dtype == np.uint8 and np.array_equal(gray, quantize.to_uint(height))
    assert set(np.unique(mask)) <= {0, 255}
    assert height.min() >= 0 and height.max() <= 255 and np.all(height[mask == 0] == 0)
    assert record["id"] == s["id"] and record["compressor"]["alpha"] > 0
    assert record["objects"] and record["camera"]["resolution"] == 32
  assert [dataset.split_of(s, 10) for s in range(10)].count("val") == 2
  # Fewer than 5 scenes: the last one is val (today's rule would give none); 1 scene: train.
  assert [dataset.split_of(s, 3) for s in range(4)] == ["train", "train", "val", "test"]
  assert dataset.split_of(0, 1) == "train" and dataset.split_of(1, 2) == "val"


def test_same_seed_gives_bit_identical_samples(tmp_path):
  config = dataset.GenConfig.from_preset("defaults", num_scenes=2, views=1, resolution=32, spp=4,
                                         test_scenes=0, seed=5)
  dataset.generate_dataset(config, tmp_path / "a", progress=False)
  dataset.generate_dataset(config, tmp_path / "b", progress=False)
  a, b = _tree(tmp_path / "a"), _tree(tmp_path / "b")
  assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)


class _Interrupt(Exception):
  pass


def test_interrupted_run_resumes_to_the_same_dataset(tmp_path):
  config = dataset.GenConfig.from_preset("defaults", **TINY)
  dataset.generate_dataset(config, tmp_path / "whole", progress=False)

  seen = []

  def stop_after_three(sid):
    seen.append(sid)
    if len(seen) == 3:
      raise _Interrupt(sid)

  out = tmp_path / "resumed"
  with pytest.raises(_Interrupt):
    dataset.generate_dataset(config, out, progress=False, on_sample=stop_after_three)
  assert not (out / "manifest.json").exists()
  # What a kill can leave: a temp file, and a sample with some files but no record.
  (out / "samples" / "s00001_v01").mkdir(parents=True, exist_ok=True)
  (out / "samples" / "s00001_v01" / ".height.abc123.tmp.exr").write_bytes(b"half")
  (out / "samples" / "s00001_v01" / "height.exr").write_bytes(b"truncated")
  (out / ".manifest.xyz.tmp.json").write_text("{")
  old = time.time() - 2 * dataset.ROOT_LEFTOVER_AGE_S  # the root is shared by shards: only old temps go.
  os.utime(out / ".manifest.xyz.tmp.json", (old, old))
  assert not dataset.is_finished(out, "s00001_v01")
  result = dataset.generate_dataset(config, out, progress=False)
  assert result["skipped"] == 3 and result["generated"] == 5
  whole, resumed = _tree(tmp_path / "whole"), _tree(out)
  assert whole.keys() == resumed.keys()
  assert [k for k in whole if whole[k] != resumed[k]] == []
  # A rerun of a finished dataset does nothing and rewrites the same manifest.
  again = dataset.generate_dataset(config, out, progress=False)
  assert again["generated"] == 0 and _tree(out) == resumed


def test_shards_make_the_same_dataset(tmp_path):
  config = dataset.GenConfig.from_preset("defaults", num_scenes=3, views=1, resolution=32, spp=4,
                                         test_scenes=0)
  dataset.generate_dataset(config, tmp_path / "whole", progress=False)
  for k in (1, 0):
    dataset.generate_dataset(config, tmp_path / "sharded", shard_index=k, num_shards=2, progress=False)
  assert not (tmp_path / "sharded" / "manifest.json").exists()  # shards write only their parts
  dataset.merge_manifest_parts(tmp_path / "sharded")
  sharded = _tree(tmp_path / "sharded")
  assert sorted(k for k in sharded if k.startswith(dataset.PARTS_DIR)) == [
      "manifest.parts/shard-00000-of-00002.json", "manifest.parts/shard-00001-of-00002.json"]
  assert _tree(tmp_path / "whole") == {k: v for k, v in sharded.items()
                                       if not k.startswith(dataset.PARTS_DIR)}
  with pytest.raises(ValueError, match="different config"):
    dataset.generate_dataset(dataclass_replace(config, resolution=64), tmp_path / "whole", progress=False)


def dataclass_replace(config, **changes):
  import dataclasses
  return dataclasses.replace(config, **changes)


# ----------------------------------------------------------------------------
# Bad meshes


def _tiny_config(mesh_dir, **kw):
  return dataset.GenConfig.from_preset("defaults", num_scenes=1, views=1, resolution=32, spp=1,
                                       test_scenes=0, mesh_dir=str(mesh_dir), **kw)


def test_empty_or_unreadable_mesh_names_the_file(tmp_path):
  meshes = tmp_path / "meshes"
  meshes.mkdir()
  (meshes / "empty.obj").write_text("")
  with pytest.raises(shapes.MeshError, match="empty.obj"):
    dataset.generate_dataset(_tiny_config(meshes), tmp_path / "out", progress=False)
  (meshes / "empty.obj").unlink()
  (meshes / "garbage.off").write_bytes(b"OFF\n3 1 0\n0 0 nan\n1 0 0\n0 1 0\n3 0 1 2\n")
  with pytest.raises(shapes.MeshError, match="garbage.off"):
    shapes.MeshFolder(meshes).load("garbage.off")
  (meshes / "garbage.off").write_bytes(b"\x00\x01 not a mesh at all \xff")
  with pytest.raises(shapes.MeshError, match="garbage.off"):
    shapes.MeshFolder(meshes).load("garbage.off")


def test_bad_meshes_are_skipped_with_a_warning_when_asked(tmp_path, caplog):
  meshes = tmp_path / "meshes"
  meshes.mkdir()
  (meshes / "a_empty.obj").write_text("")
  (meshes / "b_broken.ply").write_bytes(b"ply\nformat nonsense\n")
  formats.write_mesh(meshes / "c_box.off", *_box())
  with caplog.at_level(logging.WARNING):
    result = dataset.generate_dataset(_tiny_config(meshes, skip_bad_meshes=True), tmp_path / "out",
                                      progress=False)
  assert len(result["manifest"]["samples"]) == 1
  assert "a_empty.obj" in caplog.text or "b_broken.ply" in caplog.text
  record = formats.read_json(tmp_path / "out" / result["manifest"]["samples"][0]["record"])
  assert {o["label"] for o in record["objects"]} == {"c_box.off"}
  # Nothing usable: an error naming the folder, not a crash.
  (meshes / "c_box.off").unlink()
  with pytest.raises(shapes.MeshError, match="no usable mesh"):
    dataset.generate_dataset(_tiny_config(meshes, skip_bad_meshes=True), tmp_path / "out2",
                             progress=False)


def _box():
  box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
  return box.vertices, box.faces


def test_modelnet_layout_holds_out_test_meshes(tmp_path):
  for name, split in (("chair_0001", "train"), ("chair_0002", "train"), ("chair_0100", "test")):
    (tmp_path / "chair" / split).mkdir(parents=True, exist_ok=True)
    formats.write_mesh(tmp_path / "chair" / split / f"{name}.off", *_box())
  source = shapes.MeshFolder(tmp_path)
  assert source.test_files == ["chair/test/chair_0100.off"]
  rng = np.random.default_rng(0)
  assert {source.sample_spec(rng)["path"] for _ in range(20)} == {"chair/train/chair_0001.off",
                                                                  "chair/train/chair_0002.off"}
  assert source.sample_spec(rng, held_out=True)["path"] == "chair/test/chair_0100.off"


def test_real_meshes_render(shared_meshes, tmp_path):
  # Three small files from the shared folder, including an uppercase .STL and a ModelNet .off.
  picked = tmp_path / "meshes"
  picked.mkdir()
  for name in ("suzanne.obj", "angle_block.STL", "modelnet_bed_0001.off"):
    if not (shared_meshes / name).is_file():
      pytest.skip(f"{shared_meshes / name} not present")
    shutil.copy(shared_meshes / name, picked / name)
  config = _tiny_config(picked)
  result = dataset.generate_dataset(dataclass_replace(config, num_scenes=2), tmp_path / "out",
                                    progress=False)
  for s in result["manifest"]["samples"]:
    assert formats.read_height(tmp_path / "out" / s["height"]).max() == pytest.approx(255)


def test_make_dataset_main(tmp_path):
  out = tmp_path / "ds"
  cmd = [sys.executable, "-m", "data_gen.make_dataset", f"--out={out}", "--num_scenes=1", "--views=1",
         "--resolution=32", "--spp=1", "--test_scenes=0", "--alpha=2"]
  proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr[-2000:]
  manifest = formats.read_json(out / "manifest.json")
  assert [s["id"] for s in manifest["samples"]] == ["s00000_v00"]
  assert manifest["presets"]["config"]["relief"]["alpha"] == 2.0


def test_preview_picture(tmp_path):
  from data_gen import preview
  config = dataset.GenConfig.from_preset("defaults", num_scenes=1, views=2, resolution=32, spp=1,
                                         test_scenes=0)
  dataset.generate_dataset(config, tmp_path / "ds", progress=False)
  preview.write_preview(preview.pick_samples(tmp_path / "ds", 2), tmp_path / "preview.png")
  picture = pictures.read_raster(tmp_path / "preview.png")
  assert picture.ndim == 3 and picture.shape[-1] == 3


def test_combined_datasets_load_as_one(tmp_path):
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top

  for part, seed in (("a", 0), ("b", 1)):
    config = dataset.GenConfig.from_preset("defaults", num_scenes=2, views=1, resolution=32, spp=1,
                                           test_scenes=0, seed=seed)
    dataset.generate_dataset(config, tmp_path / part, progress=False)
  combined = dataset.combine_datasets(tmp_path, ["a", "b"])
  manifest = datasets.load_manifest(tmp_path)
  assert len(manifest.samples) == len(combined["samples"]) == 4
  assert [s.id for s in manifest.samples] == ["a/s00000_v00", "a/s00001_v00", "b/s00000_v00",
                                              "b/s00001_v00"]
  assert sorted({s.scene for s in manifest.samples}) == [0, 1, 2, 3]
  height, _ = datasets.read_sample(manifest.samples[3])
  assert height.shape == (32, 32)


# ----------------------------------------------------------------------------
# Checks before writing, one-line errors, clean-up on interruption


def test_impossible_values_are_refused_before_anything_is_made():
  from data_gen import basrelief  # pylint: disable=g-import-not-at-top
  from gdc_jax import errors  # pylint: disable=g-import-not-at-top

  for field, value in (("num_scenes", 0), ("views", 0), ("resolution", 1), ("spp", 0),
                       ("test_scenes", -1)):
    with pytest.raises(errors.ConfigError, match=f"{field} = {value}"):
      dataset.GenConfig.from_preset("defaults", **{field: value})
  for field, value in (("alpha", float("nan")), ("alpha", -1.0), ("detail_boost", float("inf")),
                       ("screen_weight", -1.0), ("top_level", 300.0)):
    with pytest.raises(errors.ConfigError, match=f"relief {field} = "):
      basrelief.ReliefParams(**{field: value})


def test_a_bad_mesh_dir_fails_before_config_json_so_the_rerun_is_not_refused(tmp_path):
  out = tmp_path / "out"
  with pytest.raises(shapes.MeshError, match="does not exist"):
    dataset.generate_dataset(_tiny_config(tmp_path / "no_such_folder"), out, progress=False)
  assert not (out / "config.json").exists()
  meshes = tmp_path / "meshes"
  meshes.mkdir()
  trimesh.creation.icosphere(subdivisions=1).export(meshes / "ball.obj")
  result = dataset.generate_dataset(_tiny_config(meshes), out, progress=False)
  assert len(result["manifest"]["samples"]) == 1


def test_make_dataset_refuses_nan_alpha_in_one_line(tmp_path):
  out = tmp_path / "ds"
  cmd = [sys.executable, "-m", "data_gen.make_dataset", f"--out={out}", "--num_scenes=1",
         "--alpha=nan"]
  proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [
      "data_gen.make_dataset: error: relief alpha = nan: need a finite number >= 0"]
  assert not out.exists()


def _children(pid: int) -> list[int]:
  """Live processes whose parent is `pid` and that are multiprocessing spawn workers."""
  found = []
  for stat in Path("/proc").glob("[0-9]*/stat"):
    try:
      fields = stat.read_text().rsplit(")", 1)[1].split()
      cmdline = (stat.parent / "cmdline").read_bytes()
    except OSError:
      continue
    if int(fields[1]) == pid and b"spawn_main" in cmdline:
      found.append(int(stat.parent.name))
  return found


def _alive(pid: int) -> bool:
  try:
    state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
  except OSError:
    return False
  return state != "Z"


def _start_with_workers(out: Path) -> tuple[subprocess.Popen, list[int]]:
  cmd = [sys.executable, "-m", "data_gen.make_dataset", f"--out={out}", "--num_scenes=60",
         "--views=2", "--resolution=64", "--spp=4", "--test_scenes=0", "--workers=2"]
  proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  deadline = time.time() + 60
  while time.time() < deadline:
    workers = _children(proc.pid)
    if len(workers) == 2 and list(out.glob("samples/*/record.json")):
      return proc, workers
    time.sleep(0.2)
  proc.kill()
  pytest.fail("the workers did not start within 60 s")


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")
def test_workers_die_with_a_killed_parent(tmp_path):
  proc, workers = _start_with_workers(tmp_path / "ds")
  proc.kill()  # SIGKILL: no clean-up code of the parent runs
  proc.wait(timeout=10)
  deadline = time.time() + 15
  while any(_alive(w) for w in workers) and time.time() < deadline:
    time.sleep(0.2)
  assert not any(_alive(w) for w in workers)


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")
def test_sigterm_stops_workers_and_leaves_no_temporaries(tmp_path):
  import signal  # pylint: disable=g-import-not-at-top

  out = tmp_path / "ds"
  proc, workers = _start_with_workers(out)
  proc.send_signal(signal.SIGTERM)
  _, stderr = proc.communicate(timeout=30)
  assert proc.returncode == 143, stderr[-2000:]
  assert stderr.strip().splitlines()[-1] == "data_gen.make_dataset: terminated"
  assert "Traceback" not in stderr
  assert not any(_alive(w) for w in workers)
  assert [p for p in out.rglob(".*.tmp*")] == []
  assert not (out / "manifest.json").exists()
