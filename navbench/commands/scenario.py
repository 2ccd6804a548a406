"""``navbench scenario show FILE [--plot PATH]`` and ``navbench scenario list``: what a scenario simulates (as a
summary and a Fig. 3-like figure, :mod:`navbench.simulation.summary`), and the scenarios plugins ship by name."""

from __future__ import annotations

import argparse

from navbench.commands import load_registry


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "scenario", help="inspect a scenario file (summary, mission figure)",
        description="Inspect a scenario file: validate it, summarise what it simulates, draw the mission.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser(
        "show", help="print a summary of the scenario's mission and sensors; --plot draws it",
        description="Validate FILE, compute (or load the cached) truth, and print the mission summary: duration, "
                    "rates, plant, speed/depth/heading/range, USBL fixes and outages, current, fin maxima.",
    )
    show.add_argument("file", help="scenario TOML file, or the id of a scenario a plugin ships (scenario list)")
    show.add_argument("--plot", metavar="PATH", default=None,
                      help="also draw the mission like the paper's Fig. 3 to PATH (.png, .svg or .pdf)")
    actions.add_parser(
        "list", help="list the scenarios plugins ship by name (navbench matrix ID works with each)",
        description="List the named scenario and matrix files the installed plugins ship: id, plugin, file.",
    )
    return parser


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        return _list(args)
    import time

    from navbench.report.plotting import check_figure_path, plot_summarized_mission
    from navbench.simulation.pipeline import get_truth
    from navbench.simulation.scenario import load_scenario
    from navbench.simulation.summary import format_summary, summarize

    # Everything that can be wrong in the command line or the file is checked before anything is computed or written.
    plot_path = check_figure_path(args.plot) if args.plot is not None else None
    registry = load_registry(args)
    scenario, raw = load_scenario(args.file, registry)
    if "matrix" in raw:  # a matrix file: its [matrix] and [strategies] tables are checked too, as 'matrix' would
        from navbench.study.matrix import resolve_matrix

        resolve_matrix(raw, registry, args.file)

    start = time.perf_counter()
    truth = get_truth(scenario, registry)
    truth_s = time.perf_counter() - start
    summary = summarize(scenario, truth, registry)
    print(format_summary(summary, truth_s))
    if plot_path is not None:
        written = plot_summarized_mission(truth, scenario, summary, plot_path)
        print(f"wrote {written}")
    return 0


def _list(args: argparse.Namespace) -> int:
    registry = load_registry(args)
    rows = [(c.id, c.plugin, str(c.obj), c.description) for c in registry if c.kind == "scenario"]
    if not rows:
        print("no named scenarios (plugins register them with registry.add_scenario)")
        return 0
    width = max(len(r[0]) for r in rows)
    for sid, plugin, path, description in rows:
        print(f"{sid:<{width}}  {plugin}: {description or '-'}\n{'':<{width}}  {path}")
    return 0
