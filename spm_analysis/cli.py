"""The `spm_aec` command: one entry point for users (run, analyze, evaluate, replay,
eig, screen, bag).

It sits on top of every layer and dispatches by module name, so that a subcommand imports
only what it needs (``analyze`` loads no ROS library, ``run`` no plotting).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from spm_sim.paths import software_version

# subcommand -> (module whose `main(argv) -> int` parses the rest of the line, help)
SUBCOMMANDS = {
    "run": ("spm_runtime.launcher", "run a scenario: simulator + one controller per machine"),
    "host": ("spm_runtime.host",
             "a run across hosts: start this host's controllers (--deployment FILE --name HOST)"),
    "observe": ("spm_runtime.discovery",
                "the environment to watch a run on this host (DOMAIN [-- COMMAND ...])"),
    "analyze": ("spm_analysis.analyze", "analyze recorded MCAP runs"),
    "evaluate": ("spm_analysis.evaluate",
                 "the paper's evaluation: S1-S3 x aec/rnc/none runs and docs/evaluation.md"),
    "replay": ("spm_runtime.replay",
               "replay a recorded run into live controllers, compare their commands; "
               "or play it back to Foxglove (--live)"),
    "bag": ("spm_analysis.bag", "recorded files: recover a file cut short, info"),
    "screen": ("spm_analysis.screen",
               "contingency screening: every fault/outage x controller kind, CCTs, on Dask"),
    "eig": ("spm_analysis.eig_cli",
            "small-signal analysis: eigenvalues, damping, participation (plant, closed loop)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="spm_aec", description=__doc__)
    parser.add_argument("--version", action="version", version=f"spm_aec {software_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    argv = sys.argv[1:] if argv is None else argv
    args, rest = build_parser().parse_known_args(argv)
    if args.command is None:
        build_parser().print_help()
        return 2
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
