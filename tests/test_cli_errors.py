"""Issue 16 cases 4, 6 and 7: a bad path or value on the command line gives one line that names
the file or the option, and a non-zero exit; never a traceback, never a silent replacement."""

from __future__ import annotations

import functools
import http.server
import threading

import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app

runner = CliRunner()


def refused(app, args: list[str], *needles: str, code: int | None = None) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert isinstance(result.exception, SystemExit) and result.exit_code != 0, result.output
    assert code is None or result.exit_code == code, result.output
    text = " ".join(result.output.split())  # the console wraps long lines
    assert "Traceback" not in text and all(n in text for n in needles), text
    return text


@pytest.fixture(scope="module")
def scenarios(exact_scenes, tmp_path_factory):
    path = tmp_path_factory.mktemp("mined") / "random.parquet"
    result = runner.invoke(data_app, ["mine", str(exact_scenes), "--kind", "random", "--out", str(path)])
    assert result.exit_code == 0, result.output
    assert runner.invoke(data_app, ["split", str(path)]).exit_code == 0
    return path


def test_an_output_path_that_is_a_regular_file(exact_world, exact_scenes, scenarios, tmp_path):
    """Case 4."""
    file = tmp_path / "file"
    file.write_text("x")
    refused(data_app, ["synth", file, "--logs", "1", "--duration-s", "30"], str(file))
    refused(data_app, ["ingest", exact_world.logs[0], "--maps", exact_world.maps, "--out", file], str(file))
    refused(data_app, ["build", exact_scenes, scenarios, "--out", file, "--preset", "fast"], str(file))
    refused(data_app, ["split", scenarios, "--out", file / "x"], str(file))


def test_a_missing_or_broken_maps_json_is_named(exact_world, tmp_path):
    """Case 6: the maps JSON is named, not the log that needed it."""
    maps = tmp_path / "maps"
    maps.mkdir()
    result = runner.invoke(data_app, ["ingest", str(exact_world.logs[0]), "--maps", str(maps), "--out",
                                      str(tmp_path / "scenes")])
    text = " ".join(result.output.split())
    assert result.exit_code == 1 and f"{maps / 'nuplan-maps-v1.0.json'}: maps JSON missing" in text, text
    (maps / "nuplan-maps-v1.0.json").write_text("{not json")
    result = runner.invoke(data_app, ["ingest", str(exact_world.logs[0]), "--maps", str(maps), "--out",
                                      str(tmp_path / "scenes")])
    text = " ".join(result.output.split())
    assert result.exit_code == 1 and f"{maps / 'nuplan-maps-v1.0.json'}: not a readable JSON file" in text, text


def test_remote_failures_say_why(tmp_path):
    """Case 6: a 404 and a closed port."""
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path)))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_address[1]}/nosuch"
        refused(data_app, ["inspect", url], f"{url}/manifest.json: HTTP 404 (File not found)")
    finally:
        httpd.shutdown()
        httpd.server_close()
    refused(data_app, ["verify", "http://127.0.0.1:1/set"], "http://127.0.0.1:1/set", "Connect call failed")


def test_values_are_checked_not_replaced(exact_scenes, tmp_path):
    """Cases 6 and 7: mine's count, spacing and tag type; build's scenes folder; evaluate's
    batch size and workers."""
    out = tmp_path / "s.parquet"
    refused(data_app, ["mine", exact_scenes, "--kind", "random", "--count", "-5", "--out", out],
            "Invalid value for '--count': Input should be greater than or equal to 1", code=2)
    refused(data_app, ["mine", exact_scenes, "--kind", "random", "--spacing-s", "-1", "--out", out],
            "Invalid value for '--spacing-s': Input should be greater than or equal to 0.05", code=2)
    refused(data_app, ["mine", exact_scenes, "--kind", "tag:nosuch", "--out", out],
            "no log has a tag of type 'nosuch'", "types there:")
    assert not out.exists()
    (tmp_path / "t.parquet").write_bytes(b"")
    refused(data_app, ["build", tmp_path / "nowhere", tmp_path / "t.parquet", "--out", tmp_path / "shards"],
            f"{tmp_path / 'nowhere'}: not a scenes folder")
    for flag, value in (("--batch-size", "0"), ("--workers", "-1")):
        text = refused(model_app, ["evaluate", "--shards", tmp_path, "--model", "stationary", flag, value], flag,
                       code=2)
        assert "buffer_size" not in text
    refused(data_app, ["inspect", tmp_path, "--cache-max-gb", "0"], "Invalid value for '--cache-max-gb'", code=2)
