"""`gdc blender-addon -o FILE`: writes the Blender add-on (gdc_jax/apps/blender_addon/).

    gdc blender-addon -o gdc_restore.zip   # legacy add-on (Blender 3.4+) and extension (4.2+)
    gdc blender-addon -o gdc_restore.py    # single-file legacy add-on

The add-on runs in Blender's own Python and imports nothing of gdc_jax: it
runs this `gdc` command, whose path the written file records (GDC_WRITTEN_BY)
as its default. Imports are the standard library's and gdc_jax.files.atomic,
so `gdc --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib.resources
import shutil
import sys
import zipfile
from pathlib import Path

from gdc_jax.files import atomic

NAME = "blender-addon"
HELP = "write the Blender add-on (.zip or .py) that restores a scene's height maps"
DESCRIPTION = ("Writes the Blender add-on (3.4 and later; an extension in 4.2+). Install it in "
               "Blender: Edit > Preferences > Add-ons > Install (4.2+: Install from Disk). It runs "
               "this gdc command, whose path it records.")
MODULE = "gdc_restore"  # the add-on's module name, and the zip's folder
OUTPUT_EXTENSIONS = (".zip", ".py")
_MARKER = 'GDC_WRITTEN_BY = ""'


def _source(name: str) -> str:
  return (importlib.resources.files("gdc_jax.apps") / "blender_addon" / name).read_text("utf-8")


def default_gdc() -> str:
  """This gdc command's path: argv[0] when run as `gdc`, else the PATH's, else beside Python."""
  script = Path(sys.argv[0])
  if script.stem == "gdc" and script.is_file():
    return str(script.absolute())
  found = shutil.which("gdc")
  if found:
    return str(Path(found).absolute())
  beside = Path(sys.executable).with_name("gdc.exe" if sys.platform == "win32" else "gdc")
  return str(beside) if beside.is_file() else ""


def addon_source(gdc: str) -> str:
  """The add-on's __init__.py, recording `gdc` as the command to run by default."""
  source = _source(f"{MODULE}.py")
  if source.count(_MARKER) != 1:
    raise AssertionError(f"{MODULE}.py has no single line {_MARKER}")
  return source.replace(_MARKER, f"GDC_WRITTEN_BY = {gdc!r}")


def write_addon(path: str | Path, gdc: str) -> Path:
  """Writes the add-on to path: a zip of gdc_restore/ (__init__.py, blender_manifest.toml), or
  the single .py; returns path."""
  path = atomic.check_output_path(path, OUTPUT_EXTENSIONS)
  source = addon_source(gdc)
  with atomic.atomic_output(path) as tmp:
    if path.suffix.lower() == ".py":
      tmp.write_text(source, encoding="utf-8")
    else:
      with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(f"{MODULE}/__init__.py", source)
        archive.writestr(f"{MODULE}/blender_manifest.toml", _source("blender_manifest.toml"))
  return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
  """Adds the flags of `gdc blender-addon` to its subparser: -o/--output FILE, --gdc PATH."""
  parser.add_argument("-o", "--output", metavar="FILE", required=True,
                      help="the add-on: .zip (a legacy add-on and a 4.2+ extension) or .py")
  parser.add_argument("--gdc", metavar="PATH", default=None,
                      help="the gdc command the add-on runs by default (default: this one; "
                           "the add-on's preferences can change it)")


def main(args: argparse.Namespace) -> int:
  """Runs `gdc blender-addon`: writes the add-on to args.output, says how to install it; 0."""
  gdc = default_gdc() if args.gdc is None else str(Path(args.gdc).absolute()) if args.gdc else ""
  path = write_addon(args.output, gdc)
  print(f"gdc: wrote the Blender add-on {path} (it runs {gdc or 'gdc from the PATH'}); in "
        "Blender: Edit > Preferences > Add-ons > Install, then enable 'GDC: restore 8-bit "
        "height maps'", file=sys.stderr)
  return 0
