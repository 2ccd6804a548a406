"""The ``navbench`` subcommands, one module each.

A command module exposes two functions and nothing else is required::

    def add_parser(subparsers) -> argparse.ArgumentParser:
        parser = subparsers.add_parser("plugins", help="...", description="...")
        parser.add_argument(...)
        return parser

    def run(args: argparse.Namespace) -> int:
        ...  # return the exit code; raise navbench.errors.NavbenchError for anything the user got wrong

To add a command, write ``navbench/commands/<name>.py`` and add its name to :data:`COMMANDS`. Rules:

* import heavy modules (numpy, pandas, matplotlib, xarray, the plugins) inside ``run``, never at module level:
  every command module is imported to build the parser, so ``navbench --version`` pays for them all;
* get components through :func:`load_registry` so ``-p MODULE`` and the plugin environment variables apply;
* print results on stdout, nothing else; errors are raised, and :func:`navbench.cli.main` reports them.

``--debug`` and ``-p`` are global options handled by :mod:`navbench.cli`; ``--debug`` may also follow the command.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from navbench.registry import Registry

#: Subcommand modules under ``navbench.commands``, in the order ``navbench --help`` lists them.
COMMANDS: tuple[str, ...] = ("plugins", "strategy", "run", "scenario", "matrix", "report")


def load_registry(args: argparse.Namespace) -> Registry:
    """The component registry for this invocation: entry-point plugins plus the ``-p MODULE`` ones."""
    from navbench.plugins import load_registry as _load_registry

    return _load_registry(extra_plugins=getattr(args, "plugin_modules", None) or ())
