"""Fake plugin distributions for tests/test_plugins.py and tests/test_cli.py.

Each folder is a site directory, as ``site-packages`` would be: a ``*.dist-info`` folder (``METADATA`` +
``entry_points.txt``, group ``navbench``) next to the plugin module, so putting the folder on ``sys.path`` makes
``importlib.metadata`` find the distribution exactly as if it were pip-installed. ``explicit`` has no dist-info: it is
importable only, for ``register()`` and ``navbench -p``.

=============  ==========================  ===========================================================
folder         distribution / entry point  behaviour
=============  ==========================  ===========================================================
good           navbench-fake-good 1.2.3    registers plant ``fake-plant`` and sensor ``fake-depth``
               ``fake_good``
broken_import  navbench-fake-broken 0.0.1  the module imports a package that does not exist
               ``fake_broken``
hook_raises    navbench-fake-raises 0.0.2  ``navbench_register`` raises ``RuntimeError``
               ``fake_raises``
duplicate      navbench-fake-twin 2.0      registers plant ``fake-plant`` too (duplicate id with good)
               ``fake_twin``
same_name      navbench-fake-impostor 0.1  declares entry point ``fake_good`` too (name clash with good)
explicit       (not installed)             module ``navbench_fake_explicit``: aiding ``fake-dvl``
=============  ==========================  ===========================================================
"""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

from navbench import plugins

FAKE_ROOT = Path(__file__).resolve().parent
SITES = ("good", "broken_import", "hook_raises", "duplicate", "same_name", "explicit")
MODULE_PREFIX = "navbench_fake_"


def isolate(monkeypatch: pytest.MonkeyPatch, *sites: str, block: tuple[str, ...] = ()) -> None:
    """Make the fake ``sites`` (folder names above) the only entry-point plugins navbench sees.

    Every entry-point name installed before (the first-party plugins, which are being written and may register
    anything or fail to import) is put in ``NAVBENCH_BLOCK_PLUGINS`` together with ``block``; the real loading
    path is used unchanged. The autoload switch is cleared and the registry cache replaced by an empty one
    (monkeypatch restores ``sys.path``, the environment and the cache). Call :func:`forget_modules` afterwards.
    """
    unknown = set(sites) - set(SITES)
    assert not unknown, f"no fake site {unknown}"
    installed = {ep.name for ep in importlib.metadata.entry_points(group=plugins.ENTRY_POINT_GROUP)}
    monkeypatch.setenv(plugins.ENV_BLOCK, ",".join(sorted(installed | set(block))))
    monkeypatch.delenv(plugins.ENV_DISABLE_AUTOLOAD, raising=False)
    for site in sites:
        monkeypatch.syspath_prepend(str(FAKE_ROOT / site))  # also invalidates the import and metadata caches
    monkeypatch.setattr(plugins, "_REGISTRY_CACHE", {})
    forget_modules()


def forget_modules() -> None:
    """Drop the fake plugin modules from ``sys.modules`` so the next test imports them afresh."""
    for name in [m for m in sys.modules if m.startswith(MODULE_PREFIX)]:
        del sys.modules[name]
