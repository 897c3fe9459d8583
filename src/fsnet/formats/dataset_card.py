"""The dataset card, ``ROOT/dataset_card.json``: the generator's description of a dataset folder, whatever its
layout (NOCS or BOP).

fsnet-synth writes it first with ``"complete": false`` (which marks the folder as its own and incomplete) and
again at the end; it holds the generator config, the seed, the camera and the counts per split. Readers of
either layout take the intrinsics and the completeness from it; real data sets have none.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fsnet.utils.atomic import atomic_write_json

DATASET_CARD = "dataset_card.json"
"""The card's file name under the dataset root."""


def read_dataset_card(root: str | Path) -> Any:
    """The parsed ``ROOT/dataset_card.json`` (a dict as fsnet-synth writes it), or None when there is none.

    Raises:
        ValueError: the file is not valid JSON (the message names it).
    """
    path = Path(root) / DATASET_CARD
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None


def generator_card(root: str | Path) -> dict[str, Any] | None:
    """The card as a generator reads it to decide whether it may write into ``root``: the dict, or None when
    there is none or it is unreadable (then it is not a card a generator wrote; the readers report it)."""
    try:
        card = read_dataset_card(root)
    except (OSError, ValueError):
        return None
    return card if isinstance(card, dict) else None


def write_dataset_card(root: str | Path, card: Mapping[str, Any]) -> Path:
    """Write ``ROOT/dataset_card.json`` atomically (sorted keys, 2-space indent: deterministic)."""
    return atomic_write_json(Path(root) / DATASET_CARD, card, indent=2, sort_keys=True)
