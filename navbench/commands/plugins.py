"""``navbench plugins``: every registered component with the plugin and distribution that provide it."""

from __future__ import annotations

import argparse
import json

from navbench.commands import load_registry
from navbench.registry import KINDS

#: Output columns: JSON key and table header.
FIELDS: tuple[tuple[str, str], ...] = (
    ("kind", "KIND"),
    ("id", "ID"),
    ("module", "MODULE"),
    ("distribution", "DISTRIBUTION"),
    ("version", "VERSION"),
    ("description", "DESCRIPTION"),
)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "plugins",
        help="list registered components (kind, id, plugin module, distribution version)",
        description="List every component the installed plugins register. Set NAVBENCH_DISABLE_PLUGIN_AUTOLOAD to "
                    "load no entry points, NAVBENCH_BLOCK_PLUGINS=a,b to skip some; -p MODULE adds one.",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list of objects, one per component")
    parser.add_argument("--kind", choices=KINDS, help="only components of this kind")
    return parser


def run(args: argparse.Namespace) -> int:
    rows = [
        {"kind": c.kind, "id": c.id, "module": c.plugin, "distribution": c.distribution, "version": c.version,
         "description": c.description}
        for c in load_registry(args)
        if args.kind is None or c.kind == args.kind
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
    elif rows:
        print(format_table(rows))
    else:
        print("no components registered")
    return 0


def format_table(rows: list[dict[str, str]]) -> str:
    """Left-aligned columns under a header and a dashed rule (like ``pip list``); "-" for an empty cell."""
    cells = [[header for _, header in FIELDS]] + [[row[key] or "-" for key, _ in FIELDS] for row in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(FIELDS))]
    cells.insert(1, ["-" * w for w in widths])
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(line, widths)).rstrip() for line in cells)
