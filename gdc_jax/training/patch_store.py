"""The training format for scale: chunked .npy files, mapped one image at a time.

Beside its EXR/PNG tree (the human-readable form), a dataset directory may
hold ``packed/``, written by ``python -m data_gen.pack DIR`` (or directly,
:func:`write_packed`)::

    packed/index.json                   {"format": "gdc_jax.packed/1",
                                         "manifest_sha256": sha256 of manifest.json,
                                         "chunks": ["chunk-00000", ...],
                                         "samples": {id: [chunk, offset, H, W,
                                                          mask_offset, mask_count]}}
    packed/chunk-00000.height.npy       float32 [n]  heights (gray levels), the chunk's
                                                     images row-major, one after another
    packed/chunk-00000.mask.npy         bool    [n]  their relief masks
    packed/chunk-00000.mask_pixels.npy  int32   [m]  flat indices row·W + col of each
                                                     image's mask pixels (ascending)

Image k of a chunk is ``height[offset : offset + H·W].reshape(H, W)``, so
images of different sides (256², 512², 1024²) share a chunk; a chunk is
closed once it holds ``chunk_bytes`` of heights.

:class:`PackedSource` has the interface of :class:`gdc_jax.training.data.ImageSource`
and gives the same arrays, so ``data.make_patch`` cuts the same patches from
it. Each access maps only that image's byte ranges (``np.memmap`` with an
offset) and the map is released when the patch is cut, so a patch reads
the pages of its P × P window (P rows) and one element of the mask pixel
list, and host memory does not grow with the dataset: no decoded image is
kept, and pages the loader touched are not held mapped.
"""

from __future__ import annotations

import hashlib
import mmap
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from gdc_jax.files import datasets
from gdc_jax.files import atomic
from gdc_jax.files import formats

PACKED_DIR = "packed"
INDEX_JSON = "index.json"
PACKED_FORMAT = "gdc_jax.packed/1"
FIELDS = {"height": np.float32, "mask": np.bool_, "mask_pixels": np.int32}
DEFAULT_CHUNK_BYTES = 128 << 20


def manifest_sha256(dataset_dir: str | os.PathLike) -> str:
  """sha256 (hex) of <dataset_dir>/manifest.json: what a packed form was made from."""
  return hashlib.sha256((Path(dataset_dir) / datasets.MANIFEST).read_bytes()).hexdigest()


def has_packed(dataset_dir: str | os.PathLike) -> bool:
  """Whether <dataset_dir>/packed/index.json exists (the trainer then reads the packed form)."""
  return (Path(dataset_dir) / PACKED_DIR / INDEX_JSON).is_file()


def chunk_file(chunk: str, field: str) -> str:
  """'chunk-00000.height.npy': the file of one field of one chunk."""
  return f"{chunk}.{field}.npy"


# ----------------------------------------------------------------------------
# Writing


def _save_npy(path: Path, array: np.ndarray) -> None:
  """np.save of a 1-D array through Python's file object, so a full disk is OSError(ENOSPC).

  (np.save writes with ndarray.tofile, which reports a full disk as a short
  write without an errno.)
  """
  with open(path, "wb") as f:
    np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(array))
    f.write(memoryview(np.ascontiguousarray(array)).cast("B"))


class _ChunkWriter:
  """Collects images and writes them as chunks into `folder` (a staging folder)."""

  def __init__(self, folder: Path, chunk_bytes: int, named_as: Path):
    self.folder, self.chunk_bytes, self.named_as = folder, int(chunk_bytes), named_as
    self.chunks: list[str] = []
    self.samples: dict[str, list[int]] = {}
    self._pending: dict[str, list[np.ndarray]] = {f: [] for f in FIELDS}
    self._sizes = {f: 0 for f in FIELDS}

  def add(self, sample_id: str, height: np.ndarray, mask: np.ndarray) -> None:
    if sample_id in self.samples:
      raise datasets.DatasetError(f"{self.named_as}: sample {sample_id!r} is packed twice")
    if height.ndim != 2 or mask.shape != height.shape:
      raise datasets.DatasetError(f"{self.named_as}: sample {sample_id!r}: height {height.shape} and "
                              f"mask {mask.shape} must be the same [H, W]")
    if height.size >= 2**31:
      raise datasets.DatasetError(f"{self.named_as}: sample {sample_id!r} has over 2^31 pixels")
    mask = np.asarray(mask, bool)
    pixels = np.flatnonzero(mask).astype(np.int32)
    h, w = height.shape
    self.samples[sample_id] = [len(self.chunks), self._sizes["height"], h, w,
                               self._sizes["mask_pixels"], int(pixels.size)]
    for field, array in (("height", height), ("mask", mask), ("mask_pixels", pixels)):
      self._pending[field].append(np.ascontiguousarray(array, FIELDS[field]).reshape(-1))
      self._sizes[field] += array.size
    if self._sizes["height"] * 4 >= self.chunk_bytes:
      self.flush()

  def flush(self) -> None:
    if not self._pending["height"]:
      return
    chunk = f"chunk-{len(self.chunks):05d}"
    for field, parts in self._pending.items():
      name = chunk_file(chunk, field)
      try:
        _save_npy(self.folder / name, np.concatenate(parts).astype(FIELDS[field]))
      except OSError as e:  # name the file the user will look for, not the staging folder's
        raise OSError(e.errno, e.strerror or str(e), str(self.named_as / name)) from e
    self.chunks.append(chunk)
    self._pending = {f: [] for f in FIELDS}
    self._sizes = {f: 0 for f in FIELDS}


def write_packed(dataset_dir: str | os.PathLike,
                 images: Iterable[tuple[str, np.ndarray, np.ndarray]],
                 chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> Path:
  """Writes <dataset_dir>/packed/ from (sample id, height [H, W], mask [H, W]) triples.

  The whole folder appears at once (atomic.atomic_directory): a killed or failed
  pack leaves the earlier packed/ (or none), never a part. The index records
  the sha256 of manifest.json, which must be written first. Host memory:
  about 2 × chunk_bytes.

  Returns:
    the packed folder.
  """
  root = Path(dataset_dir).absolute()
  digest = manifest_sha256(root)
  final = root / PACKED_DIR
  atomic.remove_stale_temporaries(final)
  with atomic.atomic_directory(final) as staging:
    writer = _ChunkWriter(staging, chunk_bytes, named_as=final)
    for sample_id, height, mask in images:
      writer.add(sample_id, height, mask)
    writer.flush()
    try:
      formats.write_json(staging / INDEX_JSON, {"format": PACKED_FORMAT, "manifest_sha256": digest,
                                           "chunks": writer.chunks, "samples": writer.samples})
    except OSError as e:
      raise OSError(e.errno, e.strerror or str(e), str(final / INDEX_JSON)) from e
  return final


def pack_dataset(dataset_dir: str | os.PathLike, chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> Path:
  """The packed form of every sample of a dataset's manifest (read with data.read_sample)."""
  manifest = datasets.load_manifest(dataset_dir)
  images = ((s.id, *datasets.read_sample(s)) for s in manifest.samples)
  return write_packed(manifest.root, images, chunk_bytes)


# ----------------------------------------------------------------------------
# Reading


def read_index(packed_dir: str | os.PathLike) -> dict:
  """The checked index.json of a packed folder (fields: module docstring)."""
  path = Path(packed_dir) / INDEX_JSON
  try:
    index = formats.read_json(path)
  except atomic.FormatError as e:
    raise datasets.DatasetError(str(e)) from e
  if not isinstance(index, dict) or index.get("format") != PACKED_FORMAT:
    raise datasets.DatasetError(f"{path}: field 'format' is not {PACKED_FORMAT!r}")
  for field, kind in (("manifest_sha256", str), ("chunks", list), ("samples", dict)):
    if not isinstance(index.get(field), kind):
      raise datasets.DatasetError(f"{path}: field {field!r} must be a {kind.__name__}")
  return index


def _header(path: Path) -> tuple[int, np.dtype, int]:
  """(byte offset of the data, dtype, length) of a 1-D .npy file."""
  try:
    with open(path, "rb") as f:
      version = np.lib.format.read_magic(f)
      read = (np.lib.format.read_array_header_1_0 if version == (1, 0) else
              np.lib.format.read_array_header_2_0)
      shape, fortran, dtype = read(f)
      offset = f.tell()
  except (OSError, ValueError) as e:
    raise datasets.DatasetError(f"{path}: not a readable .npy chunk ({e})") from e
  if len(shape) != 1 or fortran:
    raise datasets.DatasetError(f"{path}: expected a 1-D array, got shape {shape}")
  size, need = path.stat().st_size, offset + shape[0] * dtype.itemsize
  if size < need:
    raise datasets.DatasetError(f"{path}: truncated ({size} bytes, its header says {need}); pack again")
  return offset, dtype, shape[0]


class PackedSource:
  """Random access to the (height, mask, mask pixel indices) of some samples, from packed/.

  Same interface and arrays as data.ImageSource (a memory map of the image
  instead of a decoded copy; see the module docstring).

  Raises:
    data.DatasetError: no packed/index.json, one made from another
      manifest.json (stale: pack again), a sample it lacks, a chunk that is
      missing or shorter than its index says.
  """

  def __init__(self, dataset_dir: str | os.PathLike, samples: Sequence[datasets.Sample]):
    if not samples:
      raise datasets.DatasetError("no samples to read")
    self.dataset_dir = Path(dataset_dir).absolute()
    self.samples = tuple(samples)
    folder = self.dataset_dir / PACKED_DIR
    index_path = folder / INDEX_JSON
    index = read_index(folder)
    if index["manifest_sha256"] != manifest_sha256(self.dataset_dir):
      raise datasets.DatasetError(
          f"{index_path}: packed from another {datasets.MANIFEST} (stale); pack it again: "
          f"python -m data_gen.pack {self.dataset_dir}")
    chunks, entries = index["chunks"], index["samples"]
    self._entries = []
    used = set()
    for sample in self.samples:
      entry = entries.get(sample.id)
      if not (isinstance(entry, list) and len(entry) == 6 and
              all(isinstance(v, int) and v >= 0 for v in entry) and entry[0] < len(chunks)):
        raise datasets.DatasetError(f"{index_path}: samples[{sample.id!r}] is missing or malformed "
                                f"({entry!r}); pack again: python -m data_gen.pack {self.dataset_dir}")
      self._entries.append(tuple(entry))
      used.add(entry[0])
    self._files = {}  # (chunk number, field) -> (path, data offset, dtype)
    for k in sorted(used):
      for field in FIELDS:
        path = folder / chunk_file(chunks[k], field)
        offset, dtype, length = _header(path)
        if dtype != FIELDS[field]:
          raise datasets.DatasetError(f"{path}: dtype {dtype}, expected {np.dtype(FIELDS[field])}")
        self._files[k, field] = (path, offset, dtype, length)
    for sample, (k, start, h, w, mask_start, count) in zip(self.samples, self._entries):
      for field, end in (("height", start + h * w), ("mask", start + h * w),
                         ("mask_pixels", mask_start + count)):
        if end > self._files[k, field][3]:
          raise datasets.DatasetError(f"{self._files[k, field][0]}: shorter than the index says "
                                  f"(sample {sample.id!r} ends at {end}); pack again")

  def __len__(self) -> int:
    return len(self.samples)

  def _map(self, chunk: int, field: str, start: int, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only array over elements [start, start + prod(shape)) of a chunk file, mapped.

    The map lives as long as the array (np.frombuffer holds the mmap object);
    a plain ndarray rather than np.memmap, whose per-operation overhead
    costs more than the map itself.
    """
    path, offset, dtype, _ = self._files[chunk, field]
    count = int(np.prod(shape))
    if not count:
      return np.zeros(shape, dtype)
    first = offset + start * dtype.itemsize
    aligned = first - first % mmap.ALLOCATIONGRANULARITY
    fd = os.open(path, os.O_RDONLY)
    try:
      region = mmap.mmap(fd, first - aligned + count * dtype.itemsize, access=mmap.ACCESS_READ,
                         offset=aligned)
    finally:
      os.close(fd)  # the map keeps its own handle
    return np.frombuffer(region, dtype, count, offset=first - aligned).reshape(shape)

  def __getitem__(self, index: int):
    """(height [H, W] float32, mask [H, W] bool, flat indices of mask pixels int32 [M]), mapped."""
    k, start, h, w, mask_start, count = self._entries[int(index)]
    return (self._map(k, "height", start, (h, w)), self._map(k, "mask", start, (h, w)),
            self._map(k, "mask_pixels", mask_start, (count,)))

  def __getstate__(self):
    return {"dataset_dir": self.dataset_dir, "samples": self.samples}

  def __setstate__(self, state):
    self.__init__(state["dataset_dir"], state["samples"])
