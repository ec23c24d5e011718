"""The `gdc` command: the subcommands of gdc_jax.apps.cli plus `gdc app` (gdc_jax.apps.app).

cli and app never import each other; this entry point composes them.
"""

from __future__ import annotations

import sys
from typing import Sequence

from gdc_jax.apps import app
from gdc_jax.apps import cli

APP_COMMAND = cli.Command(
    "app", "a local web page: drop a height map, see it lit, download it",
    "Starts a local page (gdc_jax.apps.app) and prints its URL.", app.add_arguments, app.main)


def main(argv: Sequence[str] | None = None) -> int:
  """Runs `gdc` with argv (default sys.argv[1:]); returns the exit status (cli.main)."""
  return cli.main(argv, commands=(APP_COMMAND,))


if __name__ == "__main__":
  sys.exit(main())
