"""Two CPU processes train with Lightning's DDP (``ddp_spawn`` inside pytest: ``ddp`` re-launches argv)."""

from __future__ import annotations

import pytest
import torch

from fsnet.cli.train import train


@pytest.mark.slow
def test_two_process_ddp_trains_and_validates(make_cfg, tmp_path):
    cfg = make_cfg("+experiment=med5", "+trainer.strategy=ddp_spawn", "trainer.devices=2", "trainer.max_epochs=1",
                   "trainer.limit_train_batches=2", "trainer.limit_val_batches=1", "trainer.num_sanity_val_steps=0",
                   "test=false", f"callbacks.last_checkpoint.dirpath={tmp_path / 'ck'}")
    train(cfg)
    checkpoint = torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)
    assert checkpoint["global_step"] == 2  # each rank ran 2 steps on its half of the data
    assert all(torch.isfinite(v).all() for v in checkpoint["state_dict"].values() if v.is_floating_point())
