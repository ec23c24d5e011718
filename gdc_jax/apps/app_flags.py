"""The flags of `gdc app` and their defaults, without numpy: `gdc app --help` stays quick.

gdc_jax.apps.app (the page) reads them from here; gdc_jax.apps.main builds the
command's parser from :func:`add_arguments` and imports the page only when it
runs (tests/test_imports.py holds `gdc app --help` to the other commands' time).
"""

from __future__ import annotations

import argparse

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 7860
DEFAULT_MAX_UPLOAD_MB = 64
DEFAULT_MAX_PIXELS = 4096 * 4096  # a page restores on the server's CPU: well below input_policy.DEFAULT_MAX_PIXELS
# Meshes made on the page: at most this many triangles (binary STL: 50 bytes each, about 100 MB).
MAX_STL_TRIANGLES = 2_000_000
STL_BYTES_PER_TRIANGLE = 50


def add_arguments(parser: argparse.ArgumentParser) -> None:
  """The flags of `gdc app`."""
  parser.add_argument("--host", default=DEFAULT_HOST,
                      help="address to bind (default %(default)s: this machine only; "
                           "0.0.0.0 shows the page to the network)")
  parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                      help="port of the page (default %(default)s)")
  parser.add_argument("--max-upload-mb", type=float, default=DEFAULT_MAX_UPLOAD_MB,
                      help="refuse larger uploads, MB (default %(default)s)")
  parser.add_argument("--max-pixels", type=int, default=DEFAULT_MAX_PIXELS,
                      help="refuse larger images, pixels (default %(default)s)")
  parser.add_argument("--max-triangles", type=int, default=MAX_STL_TRIANGLES,
                      help="refuse larger STL reliefs, triangles (default %(default)s, "
                           f"{STL_BYTES_PER_TRIANGLE} bytes each)")
  parser.add_argument("--no-warm-up", dest="warm_up", action="store_false",
                      help="start serving before the model is loaded and compiled")
