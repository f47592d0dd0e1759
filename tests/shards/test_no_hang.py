"""No hang (issue 25, case 7): a FIFO named ``manifest.json`` (or named as a shard), a manifest that
is a link to ``/dev/zero``, and HTTP servers that trickle one byte at a time or stall after the
headers all end in one named error within a few seconds: only regular files are opened, and every
network read has a read timeout and the request a deadline (here made small by the environment
variables). Also: URLs are stored and shown without their credentials (case 4's helper)."""

from __future__ import annotations

import http.server
import os
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tests.shards import write_set
from tofg_data.shards import ShardSet
from tofg_data.shards.remote import (DEADLINE_ENV, READ_TIMEOUT_ENV, Location, network_limits, redact_text, redact_url,
                                     remote_error)
from tofg_data.shards.verify import verify_shards

runner = CliRunner()


def within(seconds: float, call):
    """``call()``'s outcome (value or exception), failing the test if it takes over ``seconds``."""
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = call()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    start = time.monotonic()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still running after {seconds} s"
    return box, time.monotonic() - start


def unreadable_manifest(result, location: str) -> str:
    """Why ``verify`` found the manifest at ``location`` unreadable (its report: one line, exit 1)."""
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    text = " ".join(result.output.split())
    head = f"{location}: 0 shards, 0 samples decoded, 1 problems: manifest.json: cannot be read ("
    assert text.startswith(head) and text.endswith(")"), text
    return text[len(head):-1]


def test_a_fifo_manifest_is_refused_at_once(tmp_path):
    os.mkfifo(tmp_path / "manifest.json")
    box, _ = within(5, lambda: ShardSet.open(tmp_path))
    assert str(box["error"]) == (f"[Errno 22] not a regular file (a FIFO); only regular files are read: "
                                 f"'{tmp_path / 'manifest.json'}'")
    box, _ = within(5, lambda: runner.invoke(data_app, ["verify", str(tmp_path)]))
    assert unreadable_manifest(box["value"], str(tmp_path)) == (
        f"[Errno 22] not a regular file (a FIFO); only regular files are read: '{tmp_path / 'manifest.json'}'")


def test_a_manifest_linked_to_dev_zero_is_not_read(tmp_path):
    (tmp_path / "manifest.json").symlink_to("/dev/zero")
    box, seconds = within(5, lambda: runner.invoke(data_app, ["verify", str(tmp_path)]))
    assert unreadable_manifest(box["value"], str(tmp_path)) == (
        f"[Errno 22] not a regular file (a device); only regular files are read: '{tmp_path / 'manifest.json'}'")
    assert seconds < 2


def test_a_fifo_listed_as_a_shard_is_a_named_problem(tmp_path):
    write_set(tmp_path, {"train": [2, 2]})
    shard = tmp_path / "train" / "shard-00001.tofg"
    shard.unlink()
    os.mkfifo(shard)
    box, _ = within(5, lambda: verify_shards(tmp_path))
    report = box["value"]
    assert [(p.shard, p.reason) for p in report.problems] == [
        ("train/shard-00001.tofg", f"cannot be read ([Errno 22] not a regular file (a FIFO); only regular files are "
                                   f"read: '{shard}')")]
    box, _ = within(5, lambda: ShardSet.open(tmp_path).get("train", 3))
    assert "file is 0 bytes, the manifest says" in str(box["error"])


class Slow:
    """A loopback HTTP server over a folder that sends the files ending in ``slow`` one byte every
    0.2 s (``stall``: the headers, then nothing)."""

    def __init__(self, root: Path, slow: str, stall: bool = False) -> None:
        class Handler(http.server.SimpleHTTPRequestHandler):
            def __init__(self, *args, **kwargs) -> None:
                super().__init__(*args, directory=str(root), **kwargs)

            def log_message(self, *args) -> None:
                pass

            def do_GET(self) -> None:
                if not self.path.endswith(slow):
                    return super().do_GET()
                data = (root / self.path.lstrip("/")).read_bytes()
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                try:
                    for i in range(len(data)):
                        time.sleep(30 if stall else 0.2)
                        self.wfile.write(data[i:i + 1])
                        self.wfile.flush()
                except OSError:  # the client gave up, as it should
                    pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def small_limits(monkeypatch):
    monkeypatch.setenv(READ_TIMEOUT_ENV, "0.5")
    monkeypatch.setenv(DEADLINE_ENV, "1")


def test_a_trickling_manifest_ends_at_the_deadline(tmp_path, small_limits):
    write_set(tmp_path / "set", {"train": [2]})
    server = Slow(tmp_path, "manifest.json")
    try:
        box, seconds = within(6, lambda: runner.invoke(data_app, ["verify", f"{server.url}/set"]))
    finally:
        server.close()
    assert unreadable_manifest(box["value"], f"{server.url}/set") == (
        f"{server.url}/set/manifest.json: the server did not send it within 1 s (${DEADLINE_ENV} plus 1 s per MiB "
        "expected)")
    assert seconds < 3


def test_a_trickling_shard_download_ends_at_its_deadline(tmp_path, small_limits):
    write_set(tmp_path / "set", {"train": [2]})
    server = Slow(tmp_path, ".tofg")
    try:
        shard_set = ShardSet.open(f"{server.url}/set", cache_dir=tmp_path / "cache")
        box, seconds = within(6, lambda: shard_set.get("train", 0))
    finally:
        server.close()
    assert str(box["error"]).startswith(f"{server.url}/set/train/shard-00000.tofg: the server did not send it within "
                                        "1.00")  # 1 s and 1 s per MiB of the shard's few hundred bytes
    assert seconds < 3
    assert not list((tmp_path / "cache").rglob("*.tofg"))


def test_a_server_that_stalls_after_the_headers_ends_at_the_read_timeout(tmp_path, small_limits):
    write_set(tmp_path / "set", {"train": [2]})
    server = Slow(tmp_path, "manifest.json", stall=True)
    try:
        box, seconds = within(6, lambda: runner.invoke(data_app, ["verify", f"{server.url}/set"]))
    finally:
        server.close()
    assert unreadable_manifest(box["value"], f"{server.url}/set") == (
        f"{server.url}/set/manifest.json: SocketTimeoutError: Timeout on reading data from socket")
    assert seconds < 3


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_bad_network_limits_are_named(monkeypatch, value):
    monkeypatch.setenv(DEADLINE_ENV, value)
    with pytest.raises(ValueError) as info:
        network_limits()
    assert str(info.value) == f"${DEADLINE_ENV} is {value!r}; it must be a number of seconds > 0"


def test_urls_lose_their_credentials_wherever_they_are_kept_or_shown():
    assert redact_url("http://user:PASS@host:8000/set") == "http://***@host:8000/set"
    assert redact_url("https://b.s3.amazonaws.com/k?X-Amz-Algorithm=AWS4&X-Amz-Credential=AKIA%2F&X-Amz-Signature=ab12"
                      "&x-amz-security-token=T&part=2") == ("https://b.s3.amazonaws.com/k?X-Amz-Algorithm=AWS4&"
                                                            "X-Amz-Credential=***&X-Amz-Signature=***&"
                                                            "x-amz-security-token=***&part=2")
    assert redact_url("https://h/p?sig=S&token=T&api_key=K&sv=2020&flag&SessionToken=X") == \
        "https://h/p?sig=***&token=***&api_key=***&sv=2020&flag&SessionToken=***"
    assert redact_url("s3://bucket/set") == "s3://bucket/set"
    location = Location.parse("http://user:PASS@host/set/")
    assert (location.text, location.url) == ("http://***@host/set", "http://user:PASS@host/set")
    assert location.name("manifest.json") == "http://***@host/set/manifest.json"
    assert redact_text("GET http://u:PASS@h/x?token=T failed; see https://ok/y") == \
        "GET http://***@h/x?token=*** failed; see https://ok/y"
    error = remote_error("http://u:PASS@h/set/manifest.json", OSError("Cannot connect to http://u:PASS@h/set"))
    assert str(error) == "http://***@h/set/manifest.json: OSError: Cannot connect to http://***@h/set"
