"""Two CPU processes (gloo) give the same mAP as one process: list states are gathered with ``cat``."""

from __future__ import annotations

import os

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from fsnet.metrics.nocs_map import NocsPoseMAP
from random_results import random_nocs_results, split_result


def _worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    images = random_nocs_results(16, seed=4)
    metric = NocsPoseMAP(iou_mode="aabb")
    for im in images[rank::world]:  # interleaved, as a DistributedSampler deals them out
        p, t = split_result(im)
        metric.update([p], [t])
    result = metric.compute()
    np.save(os.path.join(out_dir, f"pose_{rank}.npy"), result["pose_ap"].numpy())
    np.save(os.path.join(out_dir, f"iou_{rank}.npy"), result["iou_ap"].numpy())
    dist.destroy_process_group()


def test_two_process_gloo_equals_single_process(tmp_path):
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    metric = NocsPoseMAP(iou_mode="aabb")
    for im in random_nocs_results(16, seed=4):
        p, t = split_result(im)
        metric.update([p], [t])
    single = metric.compute()
    for rank in (0, 1):
        np.testing.assert_allclose(np.load(tmp_path / f"pose_{rank}.npy"), single["pose_ap"].numpy(),
                                   atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(np.load(tmp_path / f"iou_{rank}.npy"), single["iou_ap"].numpy(),
                                   atol=1e-12, equal_nan=True)
