"""``fsnet-score --bop ROOT RESULTS.csv``: ADD(-S) accuracy of a BOP results file against a BOP data set.

The targets are those of ``test_targets_bop19.json`` (or ``--targets``; without the file, every annotated
instance of the split), only of the objects ``--objects`` when given. For each target (image, object,
``inst_count``) the ``inst_count`` highest-scored estimates of that object in that image are kept and matched,
in score order, each to the not yet matched ground-truth instance with the smallest error (the ``inst_count``
most visible instances of the object are the candidates); a target instance left without an estimate is a
failure. Errors and the accuracy rule: :mod:`fsnet.metrics.add_accuracy` (models from ``models_eval/`` when
present, else ``models/``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from fsnet.formats.bop import BOP_UNIT_M, BopLayout, BopTarget, model_name, read_results
from fsnet.metrics.add_accuracy import AddAccuracy, add_tables


def split_targets(layout: BopLayout, split: str) -> list[BopTarget]:
    """Every annotated instance of a split as targets (one per image and object, counting its instances)."""
    out = []
    for image in layout.images(split):
        counts: dict[int, int] = defaultdict(int)
        for gt in image.gts:
            counts[gt.obj_id] += 1
        out.extend(BopTarget(image.scene.scene_id, image.im_id, obj, n) for obj, n in sorted(counts.items()))
    return out


def score_bop(root: str | Path, results: str | Path, targets: str | Path | None = None,
              split: str = "test", objects: Sequence[int] | None = None) -> dict:
    """The ADD(-S) document (:func:`fsnet.metrics.add_accuracy.add_tables`) of a results CSV.

    Args:
        root: the BOP data set.
        results: the results CSV (:mod:`fsnet.formats.bop.results`).
        targets: the targets file, relative to ``root`` or absolute (None: ``test_targets_bop19.json`` when the
            root has it, else every annotated instance of ``split``).
        split: the split folder the targets refer to.
        objects: score only the targets of these object ids (a model of some of the data set's objects, as
            ``data.objects`` chooses them; None: every target).

    Raises:
        ValueError, FileNotFoundError: an unreadable results file, targets file or data set; a target whose
            image lacks the instances it asks for (the message names the file and what is wrong).
    """
    layout = BopLayout(root)
    estimates = read_results(results)
    if targets is not None:
        target_list = layout.targets(targets)
    elif layout.has_targets():
        target_list = layout.targets()
    else:
        target_list = split_targets(layout, split)
    if objects is not None:
        target_list = [t for t in target_list if t.obj_id in {int(o) for o in objects}]
    if not target_list:
        raise ValueError(f"{root}: no targets to score")
    infos = layout.models_info
    objects = sorted({t.obj_id for t in target_list})
    unknown = [o for o in objects if o not in infos]
    if unknown:
        raise ValueError(f"{root}: target object id(s) {unknown} not in models_info.json")
    index = {obj: c for c, obj in enumerate(objects)}
    metric = AddAccuracy([layout.model_points(o) * BOP_UNIT_M for o in objects],
                         [infos[o].diameter * BOP_UNIT_M for o in objects], [infos[o].symmetric for o in objects],
                         names=[model_name(o) for o in objects])
    by_key = defaultdict(list)
    for e in estimates:
        by_key[(e.scene_id, e.im_id, e.obj_id)].append(e)
    scenes = {s.scene_id: s for s in layout.scenes(split)}
    classes, errors = [], []
    for k, target in enumerate(target_list):
        where = f"target {k} (scene {target.scene_id}, image {target.im_id}, obj_id {target.obj_id})"
        if target.scene_id not in scenes:
            raise ValueError(f"{where}: scene not in {layout.root / split}")
        try:
            image = scenes[target.scene_id].image(target.im_id)
        except KeyError as err:
            raise ValueError(f"{where}: {err.args[0]}") from None
        gts = sorted((g for g in image.gts if g.obj_id == target.obj_id), key=lambda g: -g.visib_fract)
        if len(gts) < target.inst_count:
            raise ValueError(f"{where}: asks for {target.inst_count} instance(s), the image annotates {len(gts)}")
        gts = gts[:target.inst_count]
        ests = sorted(by_key.get((target.scene_id, target.im_id, target.obj_id), []), key=lambda e: -e.score)
        ests = ests[:target.inst_count]
        c = index[target.obj_id]
        err = np.full((len(ests), len(gts)), np.inf)
        if ests:
            R_pred = torch.as_tensor(np.stack([e.R for e in ests]))
            t_pred = torch.as_tensor(np.stack([e.t for e in ests])) * BOP_UNIT_M
            R_gt = torch.as_tensor(np.stack([g.R for g in gts]))
            t_gt = torch.as_tensor(np.stack([g.t for g in gts])) * BOP_UNIT_M
            pairs = [(i, j) for i in range(len(ests)) for j in range(len(gts))]
            ii, jj = [p[0] for p in pairs], [p[1] for p in pairs]
            values = metric.errors(torch.full((len(pairs),), c), R_pred[ii], t_pred[ii], R_gt[jj], t_gt[jj])
            err[ii, jj] = np.nan_to_num(values.numpy(), nan=np.inf)
        taken = np.full(len(gts), np.inf)
        free = np.ones(len(gts), dtype=bool)
        for i in range(len(ests)):  # score order
            j = int(np.argmin(np.where(free, err[i], np.inf))) if free.any() else None
            if j is not None and free[j]:
                taken[j], free[j] = err[i, j], False
        classes.extend([c] * len(gts))
        errors.extend(taken.tolist())
    metric.update(torch.tensor(classes), errors=torch.tensor(errors, dtype=torch.float64))
    doc = add_tables(metric.compute(), metric.names)
    doc["num_estimates"] = len(estimates)
    return doc
