"""docs/cli.md is the parsers' own help (spm_analysis.cli_reference), and list options add up
when repeated."""

from __future__ import annotations

import importlib

import pytest

from spm_analysis import cli_reference
from spm_analysis.cli import SUBCOMMANDS
from spm_analysis.evaluate import build_parser as build_evaluate_parser
from spm_runtime.replay import build_parser as build_replay_parser


def test_the_cli_reference_is_in_step_with_the_parsers():
    current = cli_reference.REFERENCE.read_text() if cli_reference.REFERENCE.exists() else ""
    assert current == cli_reference.render(), (
        f"docs/cli.md is out of step with the argparse parsers: run {cli_reference.REGENERATE}")


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_subcommand_has_a_parser_and_a_section(name):
    module = importlib.import_module(SUBCOMMANDS[name][0])
    assert callable(getattr(module, "build_parser", None)), (
        f"{SUBCOMMANDS[name][0]} needs a build_parser() for docs/cli.md")
    assert f"## `spm_aec {name}`" in cli_reference.render()


def test_replay_machines_repeated_add_up():
    parse = build_replay_parser().parse_args
    assert parse(["run.mcap", "--machine", "7", "--machine", "30"]).machine == [7, 30]
    assert parse(["run.mcap", "--machine", "7", "30"]).machine == [7, 30]
    assert parse(["run.mcap"]).machine is None


def test_evaluate_lists_repeated_add_up_and_default_to_every_choice():
    args = build_evaluate_parser().parse_args(["--kinds", "aec", "--kinds", "none"])
    assert args.kinds == ["aec", "none"]
    assert args.readings is None  # main() takes every reading then
