"""Atomic file writing: a file appears under its name complete, or not at all.

The content first goes to a hidden temporary file in the target's folder (``.<name>.<pid>.<random>.tmp``,
which :data:`TEMP_GLOB` matches, so a resumed run can clear what a killed one left), then ``os.replace``
renames it into place; the rename is atomic on POSIX within one file system. On any failure, Ctrl-C
included, the temporary files are removed and an existing file of that name keeps its old content.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from pathlib import Path
from typing import Any

TEMP_GLOB = ".*.tmp"
"""Glob pattern of the temporary files (for clearing those of an interrupted writer)."""


def _write_temp(path: Path, data: bytes) -> Path:
    """Write ``data`` under a fresh hidden name next to ``path``; return that name."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # 0o666 so the umask applies as usual
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def atomic_write_files(items: Iterable[tuple[str | Path, bytes]]) -> list[Path]:
    """Make several files appear atomically, in the given order (missing folders are created).

    Every content is written to its temporary file first; only then is each renamed into place, so a
    failure while writing leaves none of the files changed. A failure between two renames leaves the earlier
    files replaced and the later ones untouched (callers that need "all or recognisably incomplete" write
    their completion marker last, as the NOCS frame writer does with the label).

    Args:
        items: ``(path, content)`` pairs.

    Returns:
        The written paths, in order.
    """
    temps: list[tuple[Path, Path]] = []
    written: list[Path] = []
    try:
        for path, data in items:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            temps.append((_write_temp(path, data), path))
        while temps:
            tmp, path = temps[0]
            os.replace(tmp, path)
            temps.pop(0)
            written.append(path)
    finally:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
    return written


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write one file atomically (its folder is created if missing); returns its path."""
    return atomic_write_files([(path, data)])[0]


def atomic_write_json(path: str | Path, obj: Any, *, indent: int = 1, sort_keys: bool = False) -> Path:
    """Write ``obj`` as standard JSON (no NaN or Infinity), newline-terminated, atomically.

    Args:
        path: the file.
        obj: plain JSON data (dicts, lists, str, finite numbers, bools, None).
        indent: spaces per nesting level.
        sort_keys: sort object keys (for files that must be byte-identical whatever the insertion order).

    Returns:
        The path.

    Raises:
        ValueError: ``obj`` is not plain JSON data (nothing is written then).
    """
    try:
        text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: expected plain JSON data ({err})") from None
    return atomic_write_bytes(path, text.encode("utf-8"))
