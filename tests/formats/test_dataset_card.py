"""The dataset card (fsnet.formats.dataset_card): deterministic JSON, read back by both layouts' readers."""

from __future__ import annotations

import pytest

from fsnet.formats.dataset_card import read_dataset_card, write_dataset_card
from fsnet.formats.nocs import NocsLayout


def test_dataset_card_round_trip(tmp_path):
    assert read_dataset_card(tmp_path) is None
    write_dataset_card(tmp_path, {"seed": 3, "generator": "fsnet-synth", "frames": {"train": 2}})
    card = read_dataset_card(tmp_path)
    assert card == {"frames": {"train": 2}, "generator": "fsnet-synth", "seed": 3}
    assert (tmp_path / "dataset_card.json").read_text().startswith('{\n  "frames": {\n    "train": 2')
    (tmp_path / "Real").mkdir()
    assert NocsLayout(tmp_path).dataset_card() == card  # the NOCS reader's card
    (tmp_path / "dataset_card.json").write_text("{oops")
    with pytest.raises(ValueError, match="dataset_card.json: not valid JSON"):
        read_dataset_card(tmp_path)
