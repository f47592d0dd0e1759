"""Summarise finished training runs side by side: a Markdown table (validation ADE per epoch, test
ADE / FDE from each run's ``eval-test.json`` as the mean +- standard deviation over seeds, each
run's margin over the best reference predictor given) and one picture with validation ADE per
epoch and against training wall time. For runs that ``compare`` did not make together (e.g. the
variants of one model trained one by one); ``compare`` itself writes the same views for its runs.

    .venv/bin/python scripts/summarise_runs.py --out DIR --reference NAME=VAL_ADE,TEST_ADE,TEST_FDE ...
        LABEL=RUN_GLOB ...      (RUN_GLOB: run folders, e.g. 'runs/tofg-gat/seed-*')
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np

from tofg_data.atomic_files import write_text_atomic
from tofg_model.pictures import pyplot
from tofg_model.training.train import read_metrics


def _runs(pattern: str) -> list[Path]:
    runs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "metrics.jsonl").exists())
    if not runs:
        raise SystemExit(f"error: {pattern}: no run folder with a metrics.jsonl")
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--reference", action="append", default=[], help="NAME=VAL_ADE,TEST_ADE,TEST_FDE")
    parser.add_argument("runs", nargs="+", help="LABEL=RUN_GLOB")
    args = parser.parse_args()
    references = {}
    for item in args.reference:
        name, values = item.split("=", 1)
        references[name] = tuple(float(v) for v in values.split(","))
    best_ade = min(v[1] for v in references.values()) if references else float("nan")
    lines = ["| model | seeds | validation ADE per epoch (mean over seeds) | test ADE (m) | test FDE (m) | "
             "test ADE margin over the best reference, per seed |", "|---|---|---|---|---|---|"]
    curves = {}
    for item in args.runs:
        label, pattern = item.split("=", 1)
        runs = _runs(pattern)
        records = [read_metrics(r / "metrics.jsonl") for r in runs]
        tests = [json.loads((r / "eval-test.json").read_text()) for r in runs if (r / "eval-test.json").exists()]
        longest = max(len(r) for r in records)
        padded = np.full((len(records), longest), np.nan)
        for k, r in enumerate(records):
            padded[k, :len(r)] = [e["val_ade"] for e in r]
        mean_curve = np.nanmean(padded, axis=0)  # each epoch over the seeds that reached it
        ade = np.array([t["ade"] for t in tests])
        fde = np.array([t["fde"] for t in tests])
        test_ade = f"{ade.mean():.4f} +- {ade.std():.4f}" if len(ade) else "-"
        test_fde = f"{fde.mean():.4f} +- {fde.std():.4f}" if len(fde) else "-"
        margins = ", ".join(f"{(best_ade - a) / best_ade:+.1%}" for a in ade) or "-"
        lines.append(f"| {label} | {len(runs)} ({len(tests)} tested) | {', '.join(f'{v:.4f}' for v in mean_curve)} | "
                     f"{test_ade} | {test_fde} | {margins} |")
        curves[label] = [(np.cumsum([e["seconds"] for e in r]), [e["val_ade"] for e in r]) for r in records]
    for name, (val, test_ade, test_fde) in references.items():
        lines.append(f"| {name} (reference) | - | {val:.4f} | {test_ade:.4f} | {test_fde:.4f} | - |")
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "runs.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    plt = pyplot()
    if plt is None:
        return
    fig, (by_epoch, by_time) = plt.subplots(1, 2, figsize=(12, 4.5))
    colours = plt.get_cmap("tab10")
    for i, (label, runs) in enumerate(curves.items()):
        for j, (seconds, values) in enumerate(runs):
            kwargs = dict(color=colours(i % 10), marker=".", alpha=0.8, label=label if j == 0 else None)
            by_epoch.plot(np.arange(1, len(values) + 1), values, **kwargs)
            by_time.plot(seconds, values, **kwargs)
    for k, (name, (val, _, _)) in enumerate(references.items()):
        for ax in (by_epoch, by_time):
            ax.axhline(val, color="0.4", linestyle=("--", ":", "-.")[k % 3], linewidth=1, label=f"{name} (val)")
    by_epoch.set(xlabel="epoch", ylabel="validation ADE (m)", title="validation ADE per epoch (one line per seed)")
    by_time.set(xlabel="training wall time (s, this machine, shared)", ylabel="validation ADE (m)",
                title="against training time")
    for ax in (by_epoch, by_time):
        ax.grid(alpha=0.3)
    by_epoch.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "runs.png", dpi=110)
    plt.close(fig)
    print(f"written: {args.out / 'runs.md'}, {args.out / 'runs.png'}")


if __name__ == "__main__":
    main()
