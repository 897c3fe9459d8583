"""FS-Net learns: the tiny network memorises a handful of objects of the tiny synthetic dataset.

The paper's loss weights and Adam (lr 3e-3 to keep the run short) train ``conf/model/fsnet_tiny.yaml`` on one
fixed batch; the poses are decoded from the network's own segmentation (no ground-truth mask) by
:func:`fsnet.models.prediction.predict_pose`. Dropout is off and pooling strided, so the heads' choice of object
points is the only random draw left. The errors are measured with BatchNorm on the batch's statistics (training
mode, no gradient): the running averages of a few samples lag the weights, and a batch of 8 carries an 8/7
variance correction, neither of which this test is about.

The bounds are far below what the initial weights give (asserted too): a loss or a gradient that does not reach
the weights, a sign error in a residual, or a decoder that ignores the rotation head cannot pass.
"""

from __future__ import annotations

import functools
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate

from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.geometry.pose_error import translation_error_cm
from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.losses import FSNetLoss
from fsnet.models.prediction import predict_pose
from fsnet.utils.config import compose_config

SAMPLES = 8
POINTS = 128
STEPS = 250  # about 15 s on one core; the errors reach 1.1 degrees, 0.4 cm and 0.2 cm here
# After the steps: loss, mean green-axis error (degrees), mean translation error (cm), mean size error (cm).
# The initial weights give about 0.19, 110 degrees, 24 cm and 7.5 cm.
BOUNDS = {"loss": 5e-4, "green_deg": 5.0, "translation_cm": 1.5, "size_cm": 1.0}


@pytest.fixture(scope="module")
def batch(tiny_root: Path) -> dict:
    """SAMPLES objects of the tiny dataset's test frames (deterministic points, no augmentation)."""
    datamodule = NocsDataModule(tiny_root, batch_size=SAMPLES, num_workers=0, persistent_workers=False,
                                test_points={"n_points": POINTS}, val_frames=1)
    datamodule.setup("test")
    batch = next(iter(datamodule.test_dataloader()))
    assert len(batch["category"]) == SAMPLES and len(set(batch["category"].tolist())) > 1
    return batch


def tiny_module() -> FSNetModule:
    net_cfg = compose_config("train", ["model=fsnet_tiny"]).model.net
    net = instantiate(net_cfg, rot_dropout=0.0, res_dropout=0.0, train_pool_sampling="stride")
    return FSNetModule(net, FSNetLoss(), functools.partial(torch.optim.Adam, lr=3e-3))


def errors(module: FSNetModule, batch: dict) -> dict[str, float]:
    """Loss and mean pose errors of the batch, the heads on the network's own segmentation (their point choice
    from a generator of its own, so that measuring leaves the training's random stream alone)."""
    with torch.no_grad():
        outputs = module.net(batch["points"], batch["category"], generator=torch.Generator().manual_seed(0))
        loss = module.loss(outputs, batch)["total"]
        pose = predict_pose(outputs, batch["category"], batch["mean_size"])
    cos = torch.nn.functional.cosine_similarity(pose["R"][..., 1], batch["green"], dim=-1)
    return {"loss": float(loss), "green_deg": float(torch.rad2deg(torch.acos(cos.clamp(-1, 1))).mean()),
            "translation_cm": float(translation_error_cm(pose["T"], batch["T"]).mean()),
            "size_cm": float(100 * (pose["size"] - batch["size"]).norm(dim=-1).mean())}


@pytest.fixture()
def one_thread():
    """One intra-op thread: a deterministic run, and no spinning OpenMP team on a busy machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_the_tiny_network_memorises_a_batch_loss_and_pose_errors_fall_below_bounds(batch, one_thread):
    torch.manual_seed(0)
    module = tiny_module().train()
    initial = errors(module, batch)
    # The random initialisation is far from every bound, so passing them below says the network learned.
    assert all(initial[k] > 3 * bound for k, bound in BOUNDS.items()), initial
    optimizer = module.configure_optimizers()["optimizer"]
    for _ in range(STEPS):
        loss = module.loss(module(batch), batch)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    final = errors(module, batch)
    assert all(final[k] < bound for k, bound in BOUNDS.items()), {"initial": initial, "final": final}
