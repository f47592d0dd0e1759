"""A tool never deletes or writes over what it did not create (issue 25, case 1): ``reproduce --out``
no longer removes ``OUT/nuplan`` unless it made it, and every command that writes files of its own
naming into an output folder (synth, ingest, build, train, compare, simulate, reproduce) refuses a
folder that holds files it did not create, before writing anything."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app
from tofg_data.dataset.card import write_card
from tofg_data.output_folders import MARKER, ForeignFolderError, claim_folder, remove_owned_folder
from tofg_model.experiments.reproduce import reproduce

runner = CliRunner()


def foreign(tmp_path, *parts: str):
    """A folder holding someone's file (``OUT/nuplan/dataset/p.db`` of the issue, by default)."""
    folder = tmp_path.joinpath(*parts) if parts else tmp_path / "x"
    (folder / "nuplan" / "dataset").mkdir(parents=True)
    (folder / "nuplan" / "dataset" / "p.db").write_text("a\n")
    return folder


def refusal(folder, action: str = "write over or delete") -> str:
    return (f"error: {folder}: holds files tofg did not create (no {MARKER} marker), so it will not {action} them; "
            "choose a new or empty folder")


def one_line(result) -> str:
    assert result.exit_code != 0 and "Traceback" not in result.output, result.output
    return " ".join(result.output.split())


def test_reproduce_never_deletes_a_nuplan_folder_it_did_not_make(tmp_path):
    out = foreign(tmp_path)
    text = one_line(runner.invoke(model_app, ["reproduce", "--out", str(out), "--budget", "smoke"]))
    assert text == refusal(out)
    assert (out / "nuplan" / "dataset" / "p.db").read_text() == "a\n"
    assert sorted(p.name for p in out.iterdir()) == ["nuplan"]  # nothing written either

    # a reproduction folder of ours in which someone put a nuplan folder: that one is not ours to remove
    ours = tmp_path / "ours"
    claim_folder(ours, "tofg-model reproduce")
    (ours / "nuplan" / "dataset").mkdir(parents=True)
    (ours / "nuplan" / "dataset" / "p.db").write_text("a\n")
    with pytest.raises(ForeignFolderError) as info:
        reproduce(ours, "smoke", echo=lambda *a: None)
    assert f"error: {info.value.filename}: {info.value.strerror}" == refusal(ours / "nuplan", "delete")
    assert (ours / "nuplan" / "dataset" / "p.db").read_text() == "a\n"


def test_claim_and_remove_only_what_is_ours(tmp_path):
    new = claim_folder(tmp_path / "a" / "b", "test")
    assert sorted(p.name for p in new.iterdir()) == [MARKER]
    (new / "file").write_text("ours")
    assert claim_folder(new, "again") == new  # marked: ours already; the marker is not rewritten
    assert (new / MARKER).read_text() == '{"created_by": "tofg", "command": "test"}\n'
    empty = tmp_path / "empty"
    empty.mkdir()
    assert claim_folder(empty, "test") == empty and (empty / MARKER).is_file()
    link = tmp_path / "link"
    link.symlink_to(new)
    with pytest.raises(ForeignFolderError):
        remove_owned_folder(link)  # a link is not followed into a folder, even one of ours
    assert (new / "file").exists()
    remove_owned_folder(new)
    assert not new.exists()
    remove_owned_folder(new)  # gone: nothing to do
    theirs = foreign(tmp_path, "theirs")
    with pytest.raises(ForeignFolderError):
        remove_owned_folder(theirs / "nuplan")
    with pytest.raises(ForeignFolderError):
        claim_folder(theirs, "test")
    assert sorted(p.name for p in theirs.iterdir()) == ["nuplan"]


def test_data_commands_refuse_a_foreign_output_folder(exact_world, exact_scenes, tmp_path):
    out = foreign(tmp_path)
    # (after the progress bar's first line)
    assert one_line(runner.invoke(data_app, ["synth", str(out), "--logs", "1", "--duration-s", "30"])
                    ).endswith(refusal(out))
    assert one_line(runner.invoke(data_app, ["ingest", str(exact_world.logs[0]), "--maps", str(exact_world.maps),
                                             "--out", str(out)])).endswith(refusal(out))
    scenarios = tmp_path / "random.parquet"
    assert runner.invoke(data_app, ["mine", str(exact_scenes), "--kind", "random", "--count", "2", "--out",
                                    str(scenarios)]).exit_code == 0
    assert runner.invoke(data_app, ["split", str(scenarios)]).exit_code == 0
    assert one_line(runner.invoke(data_app, ["build", str(exact_scenes), str(scenarios), "--out", str(out),
                                             "--preset", "fast"])).endswith(refusal(out))
    text = one_line(runner.invoke(model_app, ["simulate", "--scenes", str(exact_scenes), "--scenarios",
                                              str(scenarios), "--planners", "expert", "--split", "train", "--num",
                                              "1", "--out", str(out)]))
    assert text.endswith(refusal(out))
    text = one_line(runner.invoke(model_app, ["compare", "--shards", str(tmp_path / "none"), "--out", str(out),
                                              "--budget", "smoke"]))
    assert text == refusal(out)
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == ["nuplan", "nuplan/dataset",
                                                                            "nuplan/dataset/p.db"]


def test_card_replaces_a_readme_only_in_a_shard_set_built_here(tmp_path):
    received = tmp_path / "received"
    received.mkdir()
    (received / "README.md").write_text("theirs\n")
    with pytest.raises(OSError) as info:
        write_card(received, "card\n")
    assert (info.value.filename, info.value.strerror) == (
        str(received), f"not a shard set built here (no {MARKER} marker), so its README.md is not written; give --out")
    assert (received / "README.md").read_text() == "theirs\n"
    assert write_card(received, "card\n", tmp_path / "card.md").read_text() == "card\n"
    (received / MARKER).write_text("{}\n")  # as build leaves it
    assert write_card(received, "card\n") == received / "README.md"
    assert (received / "README.md").read_text() == "card\n"
