"""``tofg-model report``: REPORT.md shows the pictures a folder holds in a fixed order, the test
results and tables, names what the run did not make, and lists the logged commands."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from tofg_cli.model import app
from tofg_model.experiments.report import COMMANDS_NAME, REPORT_NAME


def test_report_shows_what_the_folder_holds_and_the_commands(tmp_path):
    for name in ("nuplan/plots/b.png", "nuplan/plots/a.png", "sample.png", "runs/fast/loss.png"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"png")
    (tmp_path / "runs/fast/eval-test.json").write_text(json.dumps(
        {"model": "tofg-gat", "epoch": 2, "samples": 75, "ade": 3.9239, "fde": 10.07, "ahe": 0.1014, "fhe": 0.1846}))
    (tmp_path / "compare").mkdir()
    (tmp_path / "compare/compare.md").write_text("# Comparison\n\n| model | ADE |\n|---|---|\n| tofg-gat | 3.9 |\n")
    (tmp_path / COMMANDS_NAME).write_text(".venv/bin/tofg-data synth x --logs 2\n.venv/bin/tofg-model train --shards s\n")
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 0, result.output
    page = (tmp_path / REPORT_NAME).read_text()
    shown = [line for line in page.splitlines() if line.startswith("![")]
    assert [s.split("](")[1] for s in shown] == ["nuplan/plots/a.png)", "sample.png)", "runs/fast/loss.png)"]
    assert ("- `runs/fast`: tofg-gat (epoch 2), 75 test samples: ADE 3.92 m, FDE 10.07 m, AHE 0.101 rad, "
            "FHE 0.185 rad") in page
    assert "| tofg-gat | 3.9 |" in page and "\n## Comparison\n" in page
    not_made = page.split("## Not made by this run")[1].split("##")[0]
    assert "compare.png" not in page and "(`tofg-model compare`)" in not_made and "attention" in not_made
    assert page.rstrip().endswith("```\ntofg-data synth x --logs 2\ntofg-model train --shards s\n```")
