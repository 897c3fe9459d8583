"""The paper's ablation table (Table 3): its rows and the four switches that tell them apart."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

SWITCHES: tuple[str, ...] = ("3DGC", "DEF", "OPR", "DR")
"""3D graph convolution encoder, online deformation, observed-point reconstruction, decoupled rotation."""

ABLATION_ROWS: dict[str, str] = {"g2l": "G2L", "g2l_dr": "G2L+DR", "med1": "Med1", "med2": "Med2",
                                 "med3": "Med3", "med4": "Med4", "med5": "Med5"}
"""Experiment name -> row label, in the paper's order."""


def ablation_switches(cfg: Mapping[str, Any]) -> dict[str, bool]:
    """The four switches of a run from its resolved config (``model.net``, ``model.loss``, ``data.augment``)."""
    net, loss = cfg["model"]["net"], cfg["model"]["loss"]
    augment = cfg["data"].get("augment") or {}
    return {"3DGC": net.get("encoder") == "3dgc", "DEF": bool(augment.get("deform", True)),
            "OPR": float(loss.get("rec", 0.0)) > 0, "DR": net.get("rotation_head") == "decoupled"}


def experiment_order(names: Iterable[str]) -> list[str]:
    """Experiment names for rows: the ablation rows first in the paper's order, then the others by name."""
    names = set(names)
    return [name for name in ABLATION_ROWS if name in names] + sorted(names - set(ABLATION_ROWS))
