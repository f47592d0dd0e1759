"""The command line: help, argument errors with exit codes, a small end-to-end synth run."""

from __future__ import annotations

import pytest
import typer
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app

runner = CliRunner()


def test_synth_help_explains_the_world():
    result = runner.invoke(data_app, ["synth", "--help"])
    assert result.exit_code == 0
    assert "IDM" in result.output and "--density" in result.output


def test_bad_arguments_exit_non_zero_with_a_reason(tmp_path):
    result = runner.invoke(data_app, ["synth", str(tmp_path), "--location", "atlantis"])
    assert result.exit_code == 2 and "atlantis" in result.output and "sg-one-north" in result.output
    result = runner.invoke(data_app, ["synth", str(tmp_path), "--density", "gridlock"])
    assert result.exit_code == 2 and "density" in result.output
    result = runner.invoke(data_app, ["synth", str(tmp_path), "--duration-s", "10"])
    assert result.exit_code == 2


def test_synth_with_report_then_stats(tmp_path):
    result = runner.invoke(data_app, ["synth", str(tmp_path), "--logs", "1", "--duration-s", "30", "--report",
                                      "--plot"])
    assert result.exit_code == 0, result.output
    assert "wrote 1 logs" in result.output and "per log" in result.output
    (png,) = (tmp_path / "plots").glob("*.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = runner.invoke(data_app, ["stats", str(tmp_path / "nuplan-v1.1" / "splits" / "mini"),
                                      "--maps", str(tmp_path / "maps")])
    assert result.exit_code == 0 and "us-nv-las-vegas-strip" in result.output


def test_stats_names_a_broken_file(tmp_path):
    bad = tmp_path / "2021.01.01.00.00.00_veh-01_00000_00030.db"
    bad.write_bytes(b"not a database at all" * 100)
    result = runner.invoke(data_app, ["stats", str(bad)])
    assert result.exit_code == 2 and bad.name in result.output  # a refused input file (tofg_cli/common.py, ERRORS)


def test_model_device_reports_torch_and_the_edge_kernel():
    result = runner.invoke(model_app, ["device"])
    assert result.exit_code == 0 and "torch" in result.output
    assert "fused edge kernel" in result.output and "built" in result.output


@pytest.mark.parametrize("cli_app", [data_app, model_app], ids=["tofg-data", "tofg-model"])
def test_every_command_summary_is_one_short_line(cli_app):
    """--help lists each command by its docstring's first paragraph: one line, so the panel never
    breaks it mid-sentence."""
    for command in cli_app.registered_commands:
        summary = command.callback.__doc__.strip().split("\n\n")[0]
        assert "\n" not in summary and len(summary) <= 80 and summary.endswith((".", ")")), summary


def _commands(group):
    for command in group.commands.values():
        yield command
        if hasattr(command, "commands"):
            yield from _commands(command)


@pytest.mark.parametrize("cli_app", [data_app, model_app], ids=["tofg-data", "tofg-model"])
def test_every_help_paragraph_is_reflowed_to_the_terminal(cli_app):
    """Typer keeps a docstring's line breaks; each paragraph must reach Rich as one line, or an
    80-column --help breaks every source line again and leaves one-word lines between them."""
    commands = list(_commands(typer.main.get_command(cli_app)))
    assert len(commands) >= 10
    for command in commands:
        for paragraph in (command.help or "").split("\n\n"):
            assert "\n" not in paragraph, (command.name, paragraph)
    result = runner.invoke(model_app, ["simulate", "--help"], terminal_width=80)
    body = result.output.split("Usage:")[1].split("╭")[0]
    assert "the planner replans every --replan-s from the TOFG" in " ".join(body.split())
    lines = [line.strip() for line in body.splitlines()[2:] if line.strip()]
    assert all(len(line) > 50 for line in lines[:-1]), lines  # filled lines, no ragged one-word ones
