"""``NNNN_meta.txt``: one line ``instance_id class_id model_name`` per instance of a frame."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from fsnet.constants import MASK_BACKGROUND


class MetaEntry(NamedTuple):
    """One line of ``NNNN_meta.txt``."""

    instance_id: int
    class_id: int
    model_name: str


def parse_meta(text: str) -> list[MetaEntry]:
    """Parse ``NNNN_meta.txt`` text (lines ``instance_id class_id model_name``; blank lines skipped)."""
    entries: list[MetaEntry] = []
    seen: set[int] = set()
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 3 or not re.fullmatch(r"-?\d+", parts[0]) or not re.fullmatch(r"-?\d+", parts[1]):
            raise ValueError(f"line {lineno}: expected 'instance_id class_id model_name', "
                             f"got {line.strip()!r}")
        entry = MetaEntry(int(parts[0]), int(parts[1]), parts[2])
        if entry.instance_id in seen:
            raise ValueError(f"line {lineno}: instance id {entry.instance_id} listed twice")
        seen.add(entry.instance_id)
        entries.append(entry)
    return entries


def format_meta(meta: Iterable[Sequence[Any]]) -> str:
    """Text of a meta file for ``(instance_id, class_id, model_name)`` entries (validated)."""
    lines = []
    seen: set[int] = set()
    for i, entry in enumerate(meta):
        if len(entry) != 3:
            raise ValueError(f"meta[{i}]: expected (instance_id, class_id, model_name), got {entry!r}")
        iid, cid, name = entry
        if not isinstance(name, str) or not name or any(ch.isspace() for ch in name) or "/" in name:
            raise ValueError(f"meta[{i}]: model name must be a non-empty word without '/', got {name!r}")
        iid, cid = _as_int(iid, f"meta[{i}] instance_id"), _as_int(cid, f"meta[{i}] class_id")
        if not 0 <= iid < MASK_BACKGROUND:
            raise ValueError(f"meta[{i}]: instance id must be in 0..{MASK_BACKGROUND - 1} to fit the "
                             f"uint8 mask, got {iid}")
        if iid in seen:
            raise ValueError(f"meta[{i}]: instance id {iid} listed twice")
        seen.add(iid)
        lines.append(f"{iid} {cid} {name}\n")
    return "".join(lines)


def _as_int(value: Any, what: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    return int(value)
