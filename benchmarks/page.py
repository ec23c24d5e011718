"""One request of the page (`gdc app`) at its limits: peak memory, time and output sizes.

Usage:
  python -m benchmarks.page                       # noise and fBm relief at the page's limit
  python -m benchmarks.page --side 1024 --kinds noise --out page.json

Each case runs in a fresh process (``python -m benchmarks.page --child ...``)
so its peak resident memory (``resource.getrusage(RUSAGE_SELF).ru_maxrss``,
the high-water mark, read after each step) is the request's own, gradio and
the model included. The process builds the page (gdc_jax.apps.app.build_app)
and calls its handlers as an upload does: on_restore (read, restore, light,
the zoomed crop), then on_files (EXR, 16-bit PNG, TIFF and the STL at the
page's defaults). An STL refused by the page's budget
(app.MAX_STL_TRIANGLES) is made again, by on_mesh, at the max error the
refusal names, i.e. the largest STL the page makes of that image. Images are
8-bit PNGs of side² pixels (default: the page's limit, app.DEFAULT_MAX_PIXELS):
'noise' is uniform noise (the worst case of a mesh: every pixel a vertex at a
small max error), 'relief' a spectral fBm height map (benchmarks.loader.fbm_field).

Rows: kind, side, per step its seconds and the peak RSS so far (MB), the
STL's triangles and MB, the result folder's MB, and the files the request
left in the app's folder outside its result folder and the upload (none expected).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KINDS = ("noise", "relief")
RSS_BOUND_MB = 2048  # what a page request may take (issue 25)


def _peak_mb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def _stl_triangles(path: Path) -> int:
  with open(path, "rb") as f:
    f.seek(80)
    return int(np.frombuffer(f.read(4), "<u4")[0])


def _image(kind: str, side: int) -> np.ndarray:
  rng = np.random.default_rng(0)
  if kind == "noise":
    return rng.integers(0, 256, (side, side), dtype=np.uint8)
  from benchmarks.loader import fbm_field  # pylint: disable=g-import-not-at-top

  field = fbm_field(rng, side)
  return np.round(np.interp(field, (field.min(), field.max()), (20, 235))).astype(np.uint8)


def child(kind: str, side: int, max_triangles: int | None = None) -> dict:
  """One request in this process; the row of the module docstring.

  max_triangles: the page's mesh budget (None: app.MAX_STL_TRIANGLES).
  """
  from gdc_jax.apps import app  # pylint: disable=g-import-not-at-top
  from gdc_jax.files import formats  # pylint: disable=g-import-not-at-top

  row = dict(kind=kind, side=side, pixels=side * side)
  with tempfile.TemporaryDirectory(prefix="gdc-page-bench-") as tmp:
    root = Path(tmp)
    upload = root / "upload" / f"{kind}.png"  # where Gradio keeps an upload: a folder of its own
    upload.parent.mkdir()
    formats.write_png(upload, _image(kind, side))
    row["upload_mb"] = upload.stat().st_size / 1e6
    budget = app.MAX_STL_TRIANGLES if max_triangles is None else max_triangles
    row["max_triangles"] = budget
    fns = {f.fn.__name__: f.fn for f in app.build_app(root, max_triangles=budget).fns.values()}
    row["start_rss_mb"] = _peak_mb()
    start = time.perf_counter()
    info, status, *_, state = fns["on_restore"](
        {"path": str(upload), "orig_name": upload.name}, "auto", "auto", False, 135.0, 25.0, 1.0,
        None, progress=lambda *a, **k: None)
    row.update(restore_s=time.perf_counter() - start, restore_rss_mb=_peak_mb(), restore=status)
    if state is None:
      raise RuntimeError(f"the page refused the upload: {info} {status}")
    start = time.perf_counter()
    *_, stl, status = fns["on_files"](state, 1.0, 10.0, None, status)
    row.update(files_s=time.perf_counter() - start, files_rss_mb=_peak_mb(), files=status)
    fits = re.search(r"a Max error of ([0-9.e+-]+)", status)
    if stl is None and fits:
      row["suggested_max_error"] = float(fits.group(1))
      start = time.perf_counter()
      stl, status = fns["on_mesh"](state, 1.0, 10.0, float(fits.group(1)), status)
      row.update(mesh_s=time.perf_counter() - start, mesh_rss_mb=_peak_mb(), mesh=status)
    if stl is not None:
      row.update(stl_triangles=_stl_triangles(Path(stl)), stl_mb=Path(stl).stat().st_size / 1e6)
    folder = Path(state["folder"])
    row["result_mb"] = sum(p.stat().st_size for p in folder.iterdir()) / 1e6
    row["leftovers"] = sorted(str(p.relative_to(root)) for p in root.rglob("*")
                              if p.is_file() and folder not in p.parents and p != upload)
  row["peak_rss_mb"] = _peak_mb()
  return row


def run(kinds, side: int, max_triangles: int | None = None) -> list[dict]:
  """Each kind in a fresh process (child)."""
  rows = []
  budget = [] if max_triangles is None else ["--max-triangles", str(max_triangles)]
  for kind in kinds:
    done = subprocess.run([sys.executable, "-m", "benchmarks.page", "--child", kind,
                           "--side", str(side), *budget], capture_output=True, text=True,
                          check=False,
                          env=dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu")))
    if done.returncode != 0:
      raise RuntimeError(f"{kind}: the request failed:\n{done.stderr[-3000:]}")
    rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
  return rows


def main() -> None:
  from gdc_jax.apps import app  # pylint: disable=g-import-not-at-top

  parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
  parser.add_argument("--side", type=int, default=int(np.sqrt(app.DEFAULT_MAX_PIXELS)),
                      help="image side in pixels (default: the page's limit)")
  parser.add_argument("--kinds", default=",".join(KINDS), help="noise, relief")
  parser.add_argument("--max-triangles", type=int, default=None,
                      help="the page's mesh budget (default app.MAX_STL_TRIANGLES)")
  parser.add_argument("--out", help="also write the rows here (JSON)")
  parser.add_argument("--child", choices=KINDS, help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.child:
    print(json.dumps(child(args.child, args.side, args.max_triangles)))
    return
  rows = run(args.kinds.split(","), args.side, args.max_triangles)
  for row in rows:
    print(json.dumps(row))
    print(f"{row['kind']} {row['side']}²: peak RSS {row['peak_rss_mb']:.0f} MB "
          f"(bound {RSS_BOUND_MB}), restore {row['restore_s']:.0f} s, files {row['files_s']:.0f} s"
          + (f", mesh {row['mesh_s']:.0f} s" if "mesh_s" in row else "")
          + f", STL {row.get('stl_triangles', 0):,} triangles / {row.get('stl_mb', 0):.0f} MB, "
          f"leftovers {row['leftovers']}", file=sys.stderr)
  if args.out:
    Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
  main()
