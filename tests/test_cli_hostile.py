"""Issue 25 cases 10 to 12 and issue 24's CLI items, from the command line: what was accepted
silently, what gave a traceback, and what said too little. Every error is one line on stderr
naming the flag or the file, with the exit code tofg_cli/common.py's ERRORS gives its type."""

from __future__ import annotations

import http.server
import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.common import ERRORS
from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app
from tests.model.test_hostile_shards import HONEST, with_tensor, write_set
from tofg_data.shards.manifest import Manifest, write_manifest
from tofg_data.tofg.factorised import MAX_SAMPLE_MB_ENV

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def one_error(result, code: int) -> str:
    """The one ``error:`` line on stderr of a command that exited with ``code``."""
    lines = result.stderr.splitlines()
    assert result.exit_code == code and len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    return lines[0]


def test_one_table_decides_every_exit_code(tmp_path):
    """Issue 24: a corrupt shard set exited 2 in train and 1 in verify; now its error has one code
    wherever it is met (2: refused input), and a command that finds problems says so with 1."""
    root = tmp_path / "set"
    write_set(root, [HONEST])
    (root / "manifest.json").write_text("{not json")
    codes = {}
    for app, args in ((data_app, ["inspect", str(root)]), (data_app, ["card", str(root), "--out", str(tmp_path / "c")]),
                      (model_app, ["train", "--shards", str(root), "--out", str(tmp_path / "run")]),
                      (model_app, ["evaluate", "--shards", str(root), "--model", "stationary"])):
        result = runner.invoke(app, args)
        line = one_error(result, result.exit_code)
        assert f"{root / 'manifest.json'}: " in line, line
        codes[args[0]] = result.exit_code
    assert set(codes.values()) == {2}, codes
    verified = runner.invoke(data_app, ["verify", str(root)])
    assert verified.exit_code == 1 and "manifest.json" in verified.stdout
    assert [code for kind, code, _ in ERRORS if kind is ValueError] == [2]


def test_python_dash_m_registers_every_command():
    """Issue 24: the __main__ guard of tofg_cli/data.py ran the app before four commands were defined."""
    for module, commands in (("tofg_cli.data", ("build", "verify", "inspect", "card")),
                             ("tofg_cli.model", ("simulate", "report"))):
        done = subprocess.run([sys.executable, "-m", module, "--help"], cwd=REPO, capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 0 and all(f" {c} " in done.stdout for c in commands), done.stdout


def test_a_long_error_is_one_unwrapped_line_off_a_terminal(tmp_path):
    long = tmp_path / ("x" * 150) / "scenes"
    result = runner.invoke(data_app, ["build", str(long), str(tmp_path / "t.parquet"), "--out", str(tmp_path / "o")])
    line = one_error(result, 2)
    assert len(line) > 200 and str(long) in line


@pytest.mark.parametrize("ratios, reason", [("", "--ratios: '': "), ("a,b,c", "--ratios: 'a,b,c': "),
                                            ("0.5,0.5", "--ratios: '0.5,0.5': ")])
def test_split_names_the_ratios_flag(tmp_path, ratios, reason):
    (tmp_path / "s.parquet").write_bytes(b"")
    assert reason in one_error(runner.invoke(data_app, ["split", str(tmp_path / "s.parquet"), "--ratios", ratios]), 2)


def test_a_picture_path_that_is_a_folder_is_refused(tmp_path):
    """render / attention / plot --out DIR/ wrote DIR.png and reported "written: DIR"."""
    folder = tmp_path / "pictures"
    folder.mkdir()
    for app, args in ((data_app, ["render", "--scenes", str(tmp_path), "--scenarios", str(tmp_path / "t.parquet")]),
                      (data_app, ["plot", str(tmp_path / "a.db"), "--maps", str(tmp_path)]),
                      (model_app, ["attention", "--checkpoint", str(tmp_path / "c.pt"), "--shards", str(tmp_path),
                                   "--sample", "0"])):
        for out, what in ((f"{folder}/", "a folder"), (str(tmp_path / "picture"), "not a .png file name")):
            line = one_error(runner.invoke(app, [*args, "--out", out]), 2)
            assert line.startswith(f"error: --out: {out.rstrip('/')} is {what}"), line
    assert not list(tmp_path.glob("*.png")) and not list(folder.iterdir())


def test_verify_checks_what_train_needs_of_the_set(tmp_path):
    """verify passed sets that train refuses: a non-object config.tofg, no val split, no shards."""
    root = tmp_path / "set"
    honest = write_set(root, [HONEST])
    write_manifest(root, Manifest.create(config={**honest.config, "tofg": [1, 2]}, code_version="test", sources={},
                                         shards=[s for s in honest.shards if s.split != "val"]))
    result = runner.invoke(data_app, ["verify", str(root)])
    assert result.exit_code == 1
    report = " ".join(result.stdout.split())
    assert "2 problems" in report
    assert "manifest.json: config.tofg is list, not a JSON object of TOFG config fields" in report
    assert "manifest.json: no samples in a 'val' split, which training reads (splits: train)" in report
    trained = runner.invoke(model_app, ["train", "--shards", str(root), "--out", str(tmp_path / "run")])
    assert "config.tofg is list" in one_error(trained, 2) and "no samples in a 'val' split" in trained.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    write_manifest(empty, Manifest.create(config={"tofg": {}}, code_version="test", shards=[], sources={}))
    result = runner.invoke(data_app, ["verify", str(empty)])
    assert result.exit_code == 1 and "no samples in a 'train' split" in result.stdout


def test_a_bad_sample_limit_is_said_once(tmp_path, monkeypatch):
    """A bad $TOFG_MAX_SAMPLE_MB was repeated once per sample."""
    root = tmp_path / "set"
    write_set(root, [HONEST] * 5)
    monkeypatch.setenv(MAX_SAMPLE_MB_ENV, "lots")
    for app, args in ((data_app, ["verify", str(root)]), (data_app, ["inspect", str(root)])):
        line = one_error(runner.invoke(app, args), 2)
        assert line == f"error: ${MAX_SAMPLE_MB_ENV} is 'lots', not a positive number of MiB", line


def test_a_redirect_loop_says_so():
    class Loop(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(302)
            self.send_header("Location", self.path)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args) -> None:
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Loop)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_address[1]}/set"
        line = one_error(runner.invoke(data_app, ["inspect", url]), 1)
        assert line == f"error: {url}/manifest.json: too many redirects (the server redirects in a loop)"
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture(scope="module")
def frameless(exact_scenes, tmp_path_factory) -> tuple[Path, Path, str]:
    """A copy of the scenes in which one log has no lidar frames (ingest accepts such a log), and
    a split table of random anchors mined from the intact scenes (so it has scenarios of that log)."""
    root = tmp_path_factory.mktemp("frameless")
    scenes = root / "scenes"
    shutil.copytree(exact_scenes, scenes)
    table = root / "random.parquet"
    assert runner.invoke(data_app, ["mine", str(exact_scenes), "--kind", "random", "--out", str(table)]).exit_code == 0
    assert runner.invoke(data_app, ["split", str(table), "--ratios", "0,0,1"]).exit_code == 0
    frames = sorted(scenes.glob("frames/location=*/log=*/part-0.parquet"))[0]
    pl.read_parquet(frames).head(0).write_parquet(frames)
    return scenes, table, frames.parent.name.removeprefix("log=")


def test_a_log_without_lidar_frames_mines_and_simulates(frameless, tmp_path):
    """mine --kind random gave an IndexError and simulate a TypeError."""
    scenes, table, empty_log = frameless
    mined = runner.invoke(data_app, ["mine", str(scenes), "--kind", "random", "--out", str(tmp_path / "r.parquet")])
    assert mined.exit_code == 0, mined.output
    logs = set(pl.read_parquet(tmp_path / "r.parquet")["log"])
    assert logs and empty_log not in logs
    result = runner.invoke(model_app, ["simulate", "--scenes", str(scenes), "--scenarios", str(table), "--planners",
                                       "expert", "--num", "2", "--duration-s", "2", "--out", str(tmp_path / "sim")])
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "sim" / "simulate.json").read_text())
    assert record["results"] and all(r["log"] != empty_log and "failed" not in r for r in record["results"])


def test_simulate_where_every_scenario_fails_exits_1(frameless, tmp_path):
    scenes, table, _ = frameless
    broken = tmp_path / "scenes"
    shutil.copytree(scenes, broken)
    shutil.rmtree(broken / "tracks")
    result = runner.invoke(model_app, ["simulate", "--scenes", str(broken), "--scenarios", str(table), "--planners",
                                       "expert", "--num", "2", "--duration-s", "2", "--out", str(tmp_path / "sim")])
    line = one_error(result, 1)
    assert line.startswith(f"error: {table}: every one of the 2 scenarios failed, e.g. "), line
    assert (tmp_path / "sim" / "simulate.json").exists()  # the failures are reported, not dropped


def test_a_picture_of_an_unknown_row_still_names_the_table(exact_scenes, tmp_path):
    """render's own conversions: a row that is not there is a ValueError through the one table."""
    table = tmp_path / "t.parquet"
    assert runner.invoke(data_app, ["mine", str(exact_scenes), "--kind", "random", "--out", str(table)]).exit_code == 0
    result = runner.invoke(data_app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(table),
                                      "--scenario", "999999", "--preset", "fast", "--out", str(tmp_path / "s.png")])
    assert "999999" in one_error(result, 2)


def test_a_sample_that_breaks_its_shard_is_named_with_its_code(tmp_path):
    """The same shard problem, met by inspect and by train, names the shard and sample, exit 2."""
    root = tmp_path / "set"
    write_set(root, [HONEST, with_tensor("lights", np.zeros((4000, 4000), np.uint8))])
    for app, args in ((data_app, ["inspect", str(root)]),
                      (model_app, ["train", "--shards", str(root), "--out", str(tmp_path / "run"), "--budget", "smoke",
                                   "--workers", "0", "--device", "cpu"])):
        line = one_error(runner.invoke(app, args), 2)
        assert "train/shard-00000.tofg: sample 1: tensor 'lights' has shape (4000, 4000)" in line, line
