"""``REPORT.md``: one page over a run folder (``make demo``'s ``demo_out/``): every picture it holds
(a frame of a log, a rendered TOFG sample, loss curves, the comparison charts, and the closed-loop
and attention pictures where a run made them), the tables, and the commands that made them, in
the order they ran (``COMMANDS.txt``, one command a line, as ``make demo`` logs them)."""

from __future__ import annotations

import json
from pathlib import Path

from tofg_data.atomic_files import write_text_atomic

REPORT_NAME = "REPORT.md"
COMMANDS_NAME = "COMMANDS.txt"
# (caption, glob under the folder): the first match of each is shown, in this order
PICTURES = (
    ("A frame of a log on its map (`tofg-data synth --plot`)", "nuplan/plots/*.png"),
    ("One TOFG sample (`tofg-data render`)", "sample.png"),
    ("Training curves (`tofg-model train`)", "runs/*/loss.png"),
    ("Every model and reference predictor, test errors (`tofg-model compare`)", "compare/compare.png"),
    ("Validation ADE per epoch (`tofg-model compare`)", "compare/curves.png"),
    ("Closed-loop run (`tofg-model simulate`)", "**/simulate.png"),
    ("TOFG-GAT's attention (`tofg-model attention`)", "**/att*.png"),
)
TABLES = ("compare/compare.md", "simulate/simulate.md")


def _commands(folder: Path) -> list[str]:
    path = folder / COMMANDS_NAME
    if not path.exists():
        return []
    # the venv's own path says nothing to a reader
    return [line.replace(".venv/bin/", "") for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _test_results(folder: Path) -> list[str]:
    """A line per ``train`` run's test evaluation (``eval-test.json``): model, samples, errors."""
    lines = []
    for path in sorted(folder.glob("runs/*/eval-test.json")):
        r = json.loads(path.read_text(encoding="utf-8"))
        lines.append(f"- `{path.parent.relative_to(folder)}`: {r['model']} (epoch {r['epoch']}), {r['samples']} test "
                     f"samples: ADE {r['ade']:.2f} m, FDE {r['fde']:.2f} m, AHE {r['ahe']:.3f} rad, "
                     f"FHE {r['fhe']:.3f} rad")
    return lines


def write_report(folder: Path) -> Path:
    """Write ``folder/REPORT.md`` and return its path; pictures and tables that are missing are left
    out, and the page says which."""
    folder = Path(folder)
    lines = [f"# {folder.name}: what `make demo` made", "",
             "Every stage on a synthetic nuPlan world: synth -> ingest -> mine -> split -> build -> train -> "
             "evaluate -> compare -> simulate -> attention. The commands are at the end.", ""]
    missing = []
    for caption, pattern in PICTURES:
        found = sorted(folder.glob(pattern))
        if not found:
            missing.append(caption)
            continue
        lines += [f"## {caption}", "", f"![{caption}]({found[0].relative_to(folder).as_posix()})", ""]
    results = _test_results(folder)
    if results:
        lines += ["## Test-split evaluation of the trained checkpoints", "", *results, ""]
    for table in TABLES:
        path = folder / table
        if path.exists():
            # its headings one level down, under this page's own
            body = [f"#{line}" if line.startswith("#") else line for line in path.read_text(encoding="utf-8").splitlines()]
            lines += [f"## `{table}`", "", *body, ""]
    if missing:
        lines += ["## Not made by this run", "", *(f"- {caption}" for caption in missing), ""]
    commands = _commands(folder)
    lines += ["## Commands", "", "```", *(commands or ["(no COMMANDS.txt in this folder)"]), "```", ""]
    path = folder / REPORT_NAME
    write_text_atomic(path, "\n".join(lines))
    return path
