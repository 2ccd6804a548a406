"""Exceptions that the CLI turns into one clear line and a non-zero exit (no traceback unless ``--debug``)."""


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
