"""One licence, said the same way everywhere: `LICENSE` holds the Apache License 2.0, pyproject.toml
declares it by its SPDX id, the card writer gives it to synthetic shard sets, and the checked-in
cards of synthetic data and the README name it."""

from __future__ import annotations

import hashlib
import re
import tomllib
from pathlib import Path

from tofg_data.dataset.card import LICENSE_SPDX, _licence

REPO = Path(__file__).resolve().parents[1]
# md5 of the Apache License 2.0 as apache.org publishes it (LICENSE-2.0.txt), from "Apache License"
# to the end of the appendix
APACHE_2_MD5 = "3b83ef96387f14655fc854ddc3c6bd57"
COPYRIGHT = "Copyright 2026 The TOFG toolkit authors"


def front_matter_licence(card: str) -> str:
    front = card.split("---\n")[1]
    return re.search(r'^license: "([^"]+)"$', front, re.MULTILINE).group(1)


def test_licence_file_is_the_apache_2_text_with_our_copyright():
    text = (REPO / "LICENSE").read_text(encoding="utf-8")
    head, _, body = text.partition("\n\n")
    assert head == COPYRIGHT
    assert hashlib.md5(body.encode()).hexdigest() == APACHE_2_MD5


def test_pyproject_declares_the_same_licence():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["license"] == LICENSE_SPDX == "Apache-2.0"
    assert project["license-files"] == ["LICENSE"]


def test_synthetic_cards_carry_it_and_real_ones_keep_nuplans_terms():
    fields, text = _licence(synthetic=True)
    assert fields == {"license": LICENSE_SPDX.lower()} and LICENSE_SPDX in text
    fields, text = _licence(synthetic=False)
    assert fields["license_name"] == "nuplan-terms-of-use"
    demo = (REPO / "data_cards" / "demo-shards.md").read_text(encoding="utf-8")
    assert front_matter_licence(demo) == LICENSE_SPDX.lower() and "license_name" not in demo.split("---\n")[1]
    assert "declares none" not in demo
    # the checked-in demo card is what `tofg-data card` writes for synthetic shards
    assert f"## Licence\n\n{_licence(synthetic=True)[1]}\n" in demo
    assert LICENSE_SPDX in (REPO / "data_cards" / "synth.md").read_text(encoding="utf-8")


def test_readme_names_it():
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert re.search(r"^## Licen[cs]e$", readme, re.MULTILINE)
    assert f"{LICENSE_SPDX}" in readme and "[LICENSE](LICENSE)" in readme
