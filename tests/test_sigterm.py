"""No orphans after SIGTERM to the main process (issue 25, case 8), what a batch scheduler sends:
``build --workers 2``, ``simulate --workers 2`` and ``reproduce`` (in its synth stage, itself a pool)
stop their workers, fork server, progress manager and resource tracker, and the stage in progress,
and exit with 143. Each command runs in its own process group, so that every process it started is
found in /proc by that group even after its parent is gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app

BIN = Path(sys.executable).parent
runner = CliRunner()


def members(group: int) -> list[int]:
    """The live processes (zombies left out: they compute nothing) of process group ``group``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:  # gone meanwhile
            continue
        state, _ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
        if int(pgrp) == group and state != "Z":
            found.append(int(entry))
    return found


def wait_for(condition, seconds: float, what: str) -> None:
    end = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < end, f"{what}: not within {seconds} s"
        time.sleep(0.05)


def terminated_leaves_nothing(argv: list[str], helpers: int, log: Path) -> None:
    """Start ``argv`` in a new process group, wait until it has at least ``helpers`` processes
    besides itself at work, send SIGTERM to it alone; it must exit with 143 and its group empty."""
    with open(log, "wb") as out:
        process = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: len(members(process.pid)) > helpers or process.poll() is not None, 120,
                 f"{helpers} helper processes")
        assert process.poll() is None, log.read_text()  # still at work when told to stop
        process.send_signal(signal.SIGTERM)
        assert process.wait(20) == 143, log.read_text()
        wait_for(lambda: not members(process.pid), 10, "every process of the command gone")
    finally:
        for pid in members(process.pid):  # a regression must not leave them computing on a shared machine
            os.kill(pid, signal.SIGKILL)
        if process.poll() is None:
            process.kill()
            process.wait()
    assert "Traceback" not in log.read_text(), log.read_text()


@pytest.fixture(scope="module")
def scenarios(exact_scenes, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sigterm") / "random.parquet"
    assert runner.invoke(data_app, ["mine", str(exact_scenes), "--kind", "random", "--out", str(path)]).exit_code == 0
    assert runner.invoke(data_app, ["split", str(path), "--ratios", "1,0,0"]).exit_code == 0
    return path


def test_build_stops_its_pool_on_sigterm(exact_scenes, scenarios, tmp_path):
    # a shard per sample at the paper preset: far more work than the time it is given
    terminated_leaves_nothing([str(BIN / "tofg-data"), "build", str(exact_scenes), str(scenarios), "--out",
                               str(tmp_path / "shards"), "--workers", "2", "--shard-size-mb", "0.01"],
                              helpers=4, log=tmp_path / "log")
    assert not (tmp_path / "shards" / "manifest.json").exists()


def test_simulate_stops_its_pool_on_sigterm(exact_scenes, scenarios, tmp_path):
    terminated_leaves_nothing([str(BIN / "tofg-model"), "simulate", "--scenes", str(exact_scenes), "--scenarios",
                               str(scenarios), "--split", "train", "--planners", "expert,idm", "--num", "6",
                               "--workers", "2", "--out", str(tmp_path / "sim")], helpers=4, log=tmp_path / "log")
    assert not (tmp_path / "sim" / "simulate.json").exists()


def test_reproduce_stops_its_stage_on_sigterm(tmp_path):
    out = tmp_path / "reproduce"
    # reproduce, synth (the stage) and synth's fork server and two workers
    terminated_leaves_nothing([str(BIN / "tofg-model"), "reproduce", "--out", str(out), "--budget", "smoke",
                               "--workers", "2"], helpers=4, log=tmp_path / "log")
    assert not (out / "_stages" / "synth.json").exists()
