"""``navbench strategy show ID [--file FILE]``: what a strategy is made of, and where each piece comes from."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "strategy", help="show what a strategy is made of (its components, their parameters and plugins)",
        description="Show a strategy: where it is defined (a plugin, or a matrix file's [strategies] table), its "
                    "propagator and aiding sources in update order, each with the plugin and distribution that "
                    "provide it, and every parameter of its factory: the strategy's value, or the default.",
    )
    parser.add_argument("action", choices=("show",), help="show: print one strategy")
    parser.add_argument("strategy_id", metavar="ID", help="strategy id (see 'navbench plugins --kind strategy')")
    parser.add_argument("--file", default=None, help="a matrix file whose [strategies] tables are searched first")
    parser.add_argument("--json", action="store_true", help="print the same as JSON")
    return parser


def _parameters(factory, given) -> list[dict]:
    """Every keyword parameter of ``factory`` (but ``setup``): its value here, whether set by the strategy."""
    import inspect

    rows = []
    for name, param in inspect.signature(factory).parameters.items():
        if name in ("self", "setup") or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        set_here = name in given
        default = None if param.default is inspect.Parameter.empty else param.default
        rows.append({"name": name, "value": given[name] if set_here else default, "set": set_here})
    return rows


def describe(strategy_id: str, registry, inline=None, source: str | None = None) -> dict:
    """The strategy as a JSON-able mapping (see the command's description)."""
    from navbench.simulation.strategy import resolve_strategy

    strategy = resolve_strategy(strategy_id, registry, inline)
    if inline and strategy_id in inline:
        origin = {"defined_in": source or "the matrix file", "plugin": None, "distribution": None}
    else:
        comp = registry.get("strategy", strategy_id)
        origin = {"defined_in": f"plugin {comp.plugin}", "plugin": comp.plugin,
                  "distribution": f"{comp.distribution} {comp.version}"}

    def component(kind: str, spec) -> dict:
        comp = registry.get(kind, spec.id)
        return {"kind": kind, "id": spec.id, "plugin": comp.plugin, "distribution": f"{comp.distribution} "
                f"{comp.version}", "parameters": _parameters(comp.obj, dict(spec.params))}

    return {"id": strategy.id, "description": strategy.description, **origin,
            "components": [component("propagator", strategy.propagator)]
            + [component("aiding", spec) for spec in strategy.aiding]}


def run(args: argparse.Namespace) -> int:
    import json

    from navbench.commands import load_registry

    registry = load_registry(args)
    inline = None
    if args.file:
        from navbench.config import load_toml

        inline = load_toml(args.file).get("strategies")
    info = describe(args.strategy_id, registry, inline, args.file)
    if args.json:
        print(json.dumps(info, indent=2, default=repr))
        return 0
    print(f"{info['id']}: {info['description'] or '(no description)'}")
    print(f"  defined in {info['defined_in']}" + (f" ({info['distribution']})" if info["distribution"] else ""))
    for i, comp in enumerate(info["components"]):
        order = "propagator" if comp["kind"] == "propagator" else f"aiding {i}"
        print(f"  {order}: {comp['id']}  ({comp['plugin']}, {comp['distribution']})")
        for p in comp["parameters"]:
            mark = "" if p["set"] else "   (default)"
            print(f"      {p['name']} = {p['value']!r}{mark}")
    print("  (the navigation loop sets the propagator's imu_rate_hz and update_rate_hz from the scenario, and matches "
          "its noise and walk parameters to the scenario's IMU, unless the strategy sets them)")
    return 0
