"""Exceptions that the CLI turns into one clear line and a non-zero exit (no traceback unless ``--debug``).

Exit codes of the ``navbench`` command: 0 done · 1 a bug (an unexpected exception, in navbench or a plugin) ·
2 bad input (:class:`NavbenchError` and its subclasses) · 3 an environment problem (:class:`EnvironmentProblem`, and
any ``OSError``: a read-only or full disk, missing permissions, an unreachable scheduler) · 130 interrupted.
"""

EXIT_OK, EXIT_BUG, EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class NavbenchError(Exception):
    """Base class of every error navbench reports to a user."""

    exit_code = 2


class ConfigError(NavbenchError):
    """A configuration value is wrong: the message names the key, the value and what is allowed."""


class MissingSensorError(ConfigError):
    """A component needs a sensor the scenario has no ``[sensors.<id>]`` table for (raised by ``RunSetup.sensor``)."""


class PluginError(NavbenchError):
    """A plugin could not be loaded or registered: the message names the plugin and its distribution."""


class ComponentError(NavbenchError):
    """A component id is unknown, or a component failed while a cell was composed or run."""


class EnvironmentProblem(NavbenchError):
    """The machine, not the input, stopped the command: disk, permissions, a scheduler (exit code 3)."""

    exit_code = EXIT_ENVIRONMENT
