r"""Writes a dataset's training format: python -m data_gen.pack DIR [--chunk_mb 128].

Reads every sample of DIR/manifest.json (the EXR heights and PNG masks, which
stay as the human-readable form) and writes DIR/packed/: chunked .npy
arrays that the trainer maps one image at a time (gdc_jax.training.patch_store), so
its host memory does not grow with the dataset. Training on DIR then reads
the packed form, and cuts the same patches as from the EXR files.

Run it after the dataset is complete (after --merge for a sharded one). The
folder appears at once when done: a killed run leaves no partial packed/
(rerun it). A manifest changed later (more shards merged, samples
regenerated) makes the packed form stale: training refuses it until it is
packed again. While it runs it holds DIR's lock (gdc_jax.files.locks, the
one an unsharded data_gen run holds): a second pack of DIR, or a pack of a
folder that data_gen is still writing, is refused on one line.
"""

from __future__ import annotations

from absl import flags

from gdc_jax import errors
from gdc_jax.files import locks
from gdc_jax.training import patch_store

_CHUNK_MB = flags.DEFINE_integer("chunk_mb", patch_store.DEFAULT_CHUNK_BYTES >> 20,
                                 "Heights per chunk file, MiB (host memory while packing: about "
                                 "twice this).", lower_bound=1)


def main(argv):
  """python -m data_gen.pack DIR: writes DIR's training format (patch_store.pack_dataset)."""
  if len(argv) != 2:
    raise errors.ConfigError("usage: python -m data_gen.pack DIR (one dataset folder)")
  # One run per dataset: a second pack, or a data_gen run still writing DIR, is refused.
  with locks.hold(argv[1], "packing"):
    folder = patch_store.pack_dataset(argv[1], chunk_bytes=_CHUNK_MB.value << 20)
  index = patch_store.read_index(folder)
  print(f"{folder}: {len(index['samples'])} samples in {len(index['chunks'])} chunks")


if __name__ == "__main__":
  errors.run(main, "data_gen.pack")
