"""docs/authoring.md documents every hook, protocol method and registry method with its real signature.

The hooks are discovered by introspection of :mod:`navbench.hookspecs` (every function carrying pluggy's spec
marker), so a new hook, a renamed argument, a new default or a changed annotation fails here until the guide shows
it. Canonical rendering: ``def name(params) -> return`` as :func:`inspect.signature` prints it, with string
annotations (``from __future__ import annotations``) unquoted, on one line of a fenced code block.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

from navbench import hookspecs, protocols
from navbench.registry import Registry

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "authoring.md"
SPEC_MARKER = f"{hookspecs.PROJECT_NAME}_spec"  # the attribute pluggy's HookspecMarker sets on a spec


class _Annotation:
    """An annotation string printed as written (inspect quotes plain strings)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def render(func) -> str:
    """``def name(a: T, *, b: U = 1) -> R``: the canonical one-line rendering of ``func``'s signature."""
    sig = inspect.signature(func)

    def plain(annotation):
        return _Annotation(annotation) if isinstance(annotation, str) else annotation

    sig = sig.replace(parameters=[p.replace(annotation=plain(p.annotation)) for p in sig.parameters.values()],
                      return_annotation=plain(sig.return_annotation))
    return f"def {func.__name__}{sig}"


def hookspec_functions() -> list:
    specs = [obj for name, obj in vars(hookspecs).items()
             if name.startswith("navbench_") and callable(obj) and hasattr(obj, SPEC_MARKER)]
    assert specs, "no hook specs found in navbench.hookspecs: has the marker attribute changed?"
    return specs


def public_methods(cls) -> list:
    """Methods defined in ``cls`` itself (not inherited), without the private ones."""
    return [obj for name, obj in vars(cls).items() if inspect.isfunction(obj) and not name.startswith("_")]


def code_lines() -> set[str]:
    """Every line of every fenced code block of the guide, stripped."""
    blocks = re.findall(r"^```[a-z]*\n(.*?)^```", GUIDE.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {line.strip() for block in blocks for line in block.splitlines()}


def test_render_matches_the_written_form():
    def navbench_example(registry: Registry, *, strict: bool = False) -> None: ...

    assert render(navbench_example) == "def navbench_example(registry: Registry, *, strict: bool = False) -> None"
    assert render(hookspecs.navbench_register) == "def navbench_register(registry: Registry) -> None"


@pytest.mark.parametrize("spec", hookspec_functions(), ids=lambda f: f.__name__)
def test_every_hook_is_documented_with_its_signature(spec):
    assert render(spec) in code_lines(), f"docs/authoring.md: add `{render(spec)}` to a code block (section Hooks)"


def test_no_documented_hook_is_stale():
    # The other direction: a hook removed or changed in hookspecs must not linger in the guide. A documented
    # signature is a bare ``def`` line; example implementations (``def navbench_register(registry):``) end in ":".
    real = {render(spec) for spec in hookspec_functions()}
    documented = {line for line in code_lines() if line.startswith("def navbench_") and not line.endswith(":")}
    assert documented <= real, f"documented hooks that no spec has: {sorted(documented - real)}"


def test_a_changed_hook_would_fail():
    # The check can fail: the same hook with one more argument is not in the guide.
    def navbench_register(registry: Registry, scenario: dict) -> None: ...

    assert render(navbench_register) not in code_lines()


@pytest.mark.parametrize("cls", [protocols.Sensor, protocols.AidingSource, protocols.StatefulAidingSource, Registry,
                                 protocols.RunSetup, protocols.Estimator], ids=lambda c: c.__name__)
def test_protocol_and_registry_methods_are_documented(cls):
    lines = code_lines()
    missing = [render(m) for m in public_methods(cls) if render(m) not in lines]
    assert public_methods(cls), f"{cls.__name__} has no public methods: has it moved?"
    assert not missing, f"docs/authoring.md lacks these {cls.__name__} signatures: {missing}"


@pytest.mark.parametrize("cls", [protocols.Sensor, protocols.AidingSource, protocols.Estimator],
                         ids=lambda c: c.__name__)
def test_protocol_attributes_are_documented(cls):
    lines = code_lines()
    for name, annotation in cls.__annotations__.items():
        assert f"{name}: {annotation}" in lines, f"docs/authoring.md: add `{name}: {annotation}` ({cls.__name__})"


def test_aiding_result_fields_are_documented():
    # Every AidingResult field has a row in the guide's table (its name in backticks in the first column).
    text = GUIDE.read_text(encoding="utf-8")
    for name in protocols.AidingResult.__dataclass_fields__:
        assert f"| `{name}` |" in text, f"docs/authoring.md: the AidingResult table lacks `{name}`"
