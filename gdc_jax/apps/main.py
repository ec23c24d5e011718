"""The `gdc` command: the subcommands of gdc_jax.apps.cli plus `gdc app` (gdc_jax.apps.app).

cli and app never import each other; this entry point composes them. A
command added here imports its module in its add_arguments, which cli calls
only when argv names the command, so `gdc --help` and the other commands'
help stay without numpy and jax (tests/test_imports.py).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from gdc_jax.apps import blender  # the standard library's and files.atomic only: cheap
from gdc_jax.apps import cli


def _run_app(args: argparse.Namespace) -> int:
  """app.main, imported only when the page runs (numpy, gradio: not for --help)."""
  from gdc_jax.apps import app  # pylint: disable=g-import-not-at-top

  return app.main(args)


def _app_arguments(parser: argparse.ArgumentParser) -> None:
  """The flags of `gdc app` (app_flags.add_arguments: no numpy); it runs app.main."""
  from gdc_jax.apps import app_flags  # pylint: disable=g-import-not-at-top

  app_flags.add_arguments(parser)
  parser.set_defaults(func=_run_app)


APP_COMMAND = cli.Command(
    "app", "a local web page: drop a height map, see it lit, download it",
    "Starts a local page (gdc_jax.apps.app) and prints its URL.", _app_arguments)
BLENDER_COMMAND = cli.Command(blender.NAME, blender.HELP, blender.DESCRIPTION,
                              blender.add_arguments, blender.main)
COMMANDS = (APP_COMMAND, BLENDER_COMMAND)  # added to cli's own (tests/test_imports.py times each)


def main(argv: Sequence[str] | None = None) -> int:
  """Runs `gdc` with argv (default sys.argv[1:]); returns the exit status (cli.main)."""
  return cli.main(argv, commands=COMMANDS)


if __name__ == "__main__":
  sys.exit(main())
