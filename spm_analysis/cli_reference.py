"""The command-line reference, docs/cli.md, generated from the subcommands' own parsers.

Every subcommand of ``spm_aec`` (``spm_analysis.cli.SUBCOMMANDS``) lives in a module with a
``build_parser()`` that builds its argparse parser without starting anything; this module
renders each parser's help (and its sub-verbs' help) at a fixed width, so the reference is
the same on every machine. A test (test/test_cli_reference.py) fails when docs/cli.md is out
of step; regenerate it with::

    .venv/bin/python -m spm_analysis.cli_reference          # rewrites docs/cli.md
    .venv/bin/python -m spm_analysis.cli_reference --check  # exit 1 if it is out of step
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
from pathlib import Path

from spm_analysis.cli import SUBCOMMANDS
from spm_analysis.cli import build_parser as build_command_parser

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "docs" / "cli.md"
WIDTH = 100  # the help's line width, fixed so that the file does not depend on the terminal
REGENERATE = ".venv/bin/python -m spm_analysis.cli_reference"

HEADER = f"""# Command-line reference

Generated from the argparse parsers of the `spm_aec` subcommands (`./spm NAME ...` runs
`spm_aec NAME ...` with the environment set up); do not edit by hand. Regenerate with
`{REGENERATE}`;
test/test_cli_reference.py fails when this file is out of step.
Options that take a list add up when repeated (`--machine 7 --machine 30` is `--machine 7 30`).
How the options combine in practice: docs/user-guide.md.
"""


def fixed_width(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The parser, and every sub-parser below it, formatting its help at WIDTH columns."""
    parser.formatter_class = functools.partial(parser.formatter_class, width=WIDTH)
    for sub in sub_parsers(parser):
        fixed_width(sub)
    return parser


def sub_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    return [choice for action in parser._actions
            if isinstance(action, argparse._SubParsersAction)
            for choice in dict.fromkeys(action.choices.values())]


def help_block(parser: argparse.ArgumentParser) -> list[str]:
    return ["```text", parser.format_help().rstrip(), "```", ""]


def subcommand_section(name: str, module_name: str, summary: str) -> list[str]:
    module = importlib.import_module(module_name)
    parser = fixed_width(module.build_parser())
    lines = [f"## `spm_aec {name}`", "", f"{summary} (`{module_name}`).", "", *help_block(parser)]
    for sub in sub_parsers(parser):
        lines += [f"### `{sub.prog}`", "", *help_block(sub)]
    return lines


def render() -> str:
    lines = [HEADER, "## `spm_aec`", "", *help_block(fixed_width(build_command_parser()))]
    for name, (module_name, summary) in SUBCOMMANDS.items():
        lines += subcommand_section(name, module_name, summary)
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m spm_analysis.cli_reference",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=REFERENCE, help="default: docs/cli.md")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the file differs from the parsers")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        current = args.out.read_text() if args.out.exists() else ""
        if current != text:
            print(f"{args.out} is out of step with the parsers: run {REGENERATE}",
                  file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
