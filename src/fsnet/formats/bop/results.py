"""BOP results CSV: the pose estimates of a method, one per line, as the BOP benchmark takes them::

    scene_id,im_id,obj_id,score,R,t,time
    1,3,1,0.93,0.1 0.2 ... (9 numbers),-12.3 45.6 789.0,0.05

``R`` is the model -> camera rotation, row-major, 9 numbers separated by spaces; ``t`` the translation in
millimetres, 3 numbers; ``time`` the seconds the method took for the whole image (-1 when unknown; BOP asks
for the same value on every line of an image). The header line is required.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsnet.formats.bop.models_info import ROTATION_TOL, rotation_deviation
from fsnet.utils.atomic import atomic_write_bytes

HEADER: tuple[str, ...] = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


@dataclass(frozen=True)
class BopEstimate:
    """One line of a results file.

    Attributes:
        scene_id, im_id, obj_id: which image and object.
        score: confidence.
        R: (3, 3) float64 model -> camera rotation.
        t: (3,) float64 millimetres.
        time: seconds for the image (-1: unknown).
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def _field_numbers(text: str, n: int, where: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise ValueError(f"{where}: expected {n} numbers separated by spaces, got {text!r}") from None
    if len(values) != n:
        raise ValueError(f"{where}: expected {n} numbers separated by spaces, got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: expected finite numbers, got {text!r}")
    return np.asarray(values, dtype=np.float64)


def parse_results(text: str, where: str = "results") -> list[BopEstimate]:
    """The estimates of a results CSV's text.

    Raises:
        ValueError: a missing or wrong header, or a bad row; the message names ``where``, the line and the
            field.
    """
    lines = text.splitlines()
    if not lines or [c.strip() for c in lines[0].split(",")] != list(HEADER):
        got = lines[0] if lines else "an empty file"
        raise ValueError(f"{where}: line 1: expected the header {','.join(HEADER)!r}, got {got!r}")
    out = []
    for number, row in enumerate(csv.reader(lines[1:]), start=2):
        if not row or all(not c.strip() for c in row):
            continue
        at = f"{where}: line {number}"
        if len(row) != len(HEADER):
            raise ValueError(f"{at}: expected {len(HEADER)} comma-separated fields, got {len(row)}")
        cells = dict(zip(HEADER, (c.strip() for c in row), strict=True))
        ids = {}
        for key in ("scene_id", "im_id", "obj_id"):
            try:
                ids[key] = int(cells[key])
            except ValueError:
                raise ValueError(f"{at}: field {key!r}: expected an integer, got {cells[key]!r}") from None
            if ids[key] < (1 if key == "obj_id" else 0):
                raise ValueError(f"{at}: field {key!r}: expected >= {1 if key == 'obj_id' else 0}, got {ids[key]}")
        scalars = {}
        for key in ("score", "time"):
            try:
                scalars[key] = float(cells[key])
            except ValueError:
                raise ValueError(f"{at}: field {key!r}: expected a number, got {cells[key]!r}") from None
            if not math.isfinite(scalars[key]):
                raise ValueError(f"{at}: field {key!r}: expected a finite number, got {cells[key]!r}")
        R = _field_numbers(cells["R"], 9, f"{at}: field 'R'").reshape(3, 3)
        off = rotation_deviation(R)
        if off > ROTATION_TOL:
            raise ValueError(f"{at}: field 'R': not a rotation (off by {off:.2g}, tolerance {ROTATION_TOL})")
        t = _field_numbers(cells["t"], 3, f"{at}: field 't'")
        out.append(BopEstimate(ids["scene_id"], ids["im_id"], ids["obj_id"], scalars["score"], R, t,
                               scalars["time"]))
    return out


def read_results(path: str | Path) -> list[BopEstimate]:
    """Read a BOP results CSV (see :func:`parse_results`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text file ({err})") from None
    return parse_results(text, str(path))


def format_results(estimates: Iterable[BopEstimate]) -> str:
    """The CSV text of some estimates (numbers in ``repr`` precision, so reading gives them back exactly)."""
    buf = io.StringIO()
    buf.write(",".join(HEADER) + "\n")
    for e in estimates:
        R = " ".join(repr(float(v)) for v in np.asarray(e.R, dtype=np.float64).reshape(9))
        t = " ".join(repr(float(v)) for v in np.asarray(e.t, dtype=np.float64).reshape(3))
        buf.write(f"{int(e.scene_id)},{int(e.im_id)},{int(e.obj_id)},{float(e.score)!r},{R},{t},"
                  f"{float(e.time)!r}\n")
    return buf.getvalue()


def write_results(path: str | Path, estimates: Iterable[BopEstimate]) -> Path:
    """Write a BOP results CSV atomically."""
    return atomic_write_bytes(path, format_results(estimates).encode("utf-8"))
