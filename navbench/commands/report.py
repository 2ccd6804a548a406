"""``navbench report RESULTS_DIR [--out DIR]``: the comparison report of a result store (HTML, Markdown, CSV)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "report", help="write the comparison report of a result store (index.html, summary.md, CSV tables)",
        description="Read a result store written by 'navbench matrix' and write a self-contained index.html "
                    "(the paper's figures, its headline numbers next to navbench's, paired comparisons, NEES/NIS "
                    "consistency, compute cost, provenance), summary.md, CSV tables (headline.csv, paired.csv, "
                    "cells.csv, consistency.csv, cost.csv, sessions.csv), provenance.json and figures/*.png.",
    )
    parser.add_argument("results_dir", metavar="RESULTS_DIR", help="result store directory (has manifest.json)")
    parser.add_argument("--out", default=None, help="report directory (default: RESULTS_DIR/report)")
    parser.add_argument("--baseline", default="unaided",
                        help="strategy the others are compared with (default: unaided, the paper's baseline)")
    parser.add_argument("--no-mission", action="store_true",
                        help="skip the mission figure (Fig. 3), which needs the scenario's truth")
    parser.add_argument("--no-observability", action="store_true",
                        help="skip the observability section (run 0 of each unswept cell stepped again; also "
                             "skipped with --no-mission)")
    parser.add_argument("--overwrite", action="store_true",
                        help="write over another matrix's report, or into a non-empty directory that is not a report")
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from navbench.commands import load_registry
    from navbench.errors import ConfigError
    from navbench.report import build_report, check_report_out
    from navbench.study.store import read_manifest

    results_dir = Path(args.results_dir)
    out = Path(args.out) if args.out else results_dir / "report"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    # Checked before the plugins load and anything is drawn: a refused --out writes nothing.
    check_report_out(out, read_manifest(results_dir), args.overwrite)
    registry = None if args.no_mission else load_registry(args)
    report = build_report(results_dir, args.out, registry=registry, baseline=args.baseline,
                          mission=not args.no_mission, overwrite=args.overwrite,
                          observability=not (args.no_mission or args.no_observability))
    headline = report.headline
    stated = headline[headline["paper"].notna()] if len(headline) else headline
    counts = report.counts()
    print(f"report of {args.results_dir}: {len(report.cells)} cell(s), {len(report.figures)} figure(s); "
          f"{counts['numeric_differ']} of {counts['numeric']} numeric paper results differ by more than 30 %; "
          f"{counts['checks_hold']} of {counts['checks']} divergence checks hold")
    for row in stated.itertuples(index=False):
        flag = "DIFFERS" if row.differs else "ok     "
        against = f"vs {row.baseline}" if row.baseline else ""
        print(f"  {flag} {row.metric:<34} {row.cell:<20} {against:<24} navbench {row.navbench:9.4g}  "
              f"paper {row.paper:9.4g}")
    for note in report.notes:
        print(f"note: {note}")
    print(f"wrote {report.out_dir / 'index.html'}, {report.out_dir / 'summary.md'} and "
          f"{len(report.files) - 2} table/provenance file(s) in {report.out_dir}")
    return 0
