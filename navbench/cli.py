"""The ``navbench`` command line (console script ``navbench = navbench.cli:main``).

Subcommands live in :mod:`navbench.commands` (one module each, see there for the two-function pattern). This module
only builds the parser and turns exceptions into exit codes: a :class:`~navbench.errors.NavbenchError` is printed as
one line ``navbench: error: <message>`` with its ``exit_code`` (2 for bad input), an ``OSError`` (disk, permissions,
network) with exit code 3, any other exception with exit code 1 (a bug), and ``--debug`` adds the traceback
(:mod:`navbench.errors` lists the codes). Nothing heavy is imported here, so ``navbench --version`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence

from navbench import __version__
from navbench.commands import COMMANDS
from navbench.errors import EXIT_BUG, EXIT_ENVIRONMENT, EXIT_INTERRUPTED, NavbenchError

PROG = "navbench"
EXIT_UNEXPECTED = EXIT_BUG  #: an exception that is not a NavbenchError nor an OSError (a bug, in navbench or a plugin)
EPILOG = ("exit codes: 0 done, 1 a bug (traceback with --debug), 2 bad input, 3 an environment problem (disk, "
          "permissions, scheduler), 130 interrupted")


def build_parser() -> argparse.ArgumentParser:
    """The full parser: global options, then one subparser per module of :data:`navbench.commands.COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Compare inertial-navigation aiding strategies on identical Monte Carlo noise draws.",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    parser.add_argument("-p", "--plugin", dest="plugin_modules", action="append", default=[], metavar="MODULE",
                        help="also load MODULE as a plugin (importable name; repeatable)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"navbench.commands.{name}")
        sub = module.add_parser(subparsers)
        # --debug after the command too; SUPPRESS keeps the global value when it is not repeated here.
        sub.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``) and return its exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv  # decided before parsing, for errors raised while the parser is built
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:  # --help, --version, usage errors: argparse already printed the message
            return exit_.code if isinstance(exit_.code, int) else 0 if exit_.code is None else 2
        debug = args.debug
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except NavbenchError as exc:
        return _report(exc, exc.exit_code, debug)
    except OSError as exc:  # the machine, not the input: a read-only or full disk, permissions, the network
        return _report(exc, EXIT_ENVIRONMENT, debug)
    except Exception as exc:
        return _report(exc, EXIT_UNEXPECTED, debug)


def _report(exc: Exception, code: int, debug: bool) -> int:
    """Print ``exc`` as one line on stderr (after its traceback with ``--debug``) and return ``code``."""
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    message = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    if isinstance(exc, OSError) and not isinstance(exc, NavbenchError):
        where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
        reason = exc.strerror or message or type(exc).__name__
        print(f"{PROG}: error: {where + ': ' if where else ''}{reason} (an environment problem: check the path, "
              "its permissions and free space)", file=sys.stderr)
        return code
    if not isinstance(exc, NavbenchError):
        message = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    if not debug and (exc.__cause__ is not None or not isinstance(exc, NavbenchError)):
        message += " (run with --debug for the traceback)"
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
