"""TensorBoard pictures of validation objects: predicted vs true 3D boxes on the RGB image, and observed
vs reconstructed points."""

from __future__ import annotations

import cv2
import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_only

from fsnet.geometry.boxes import make_rt, project_box
from fsnet.visualization.pose_drawing import PRED_COLOUR, TRUE_COLOUR, crop_around, draw_box


def picture_writer(trainer: L.Trainer, pl_module: L.LightningModule, every_n_epochs: int):
    """``(TensorBoard SummaryWriter, pl_module.vis_batch)`` when a picture callback should draw now, else None:
    not while sanity checking, every ``every_n_epochs``-th epoch, only with a TensorBoard logger and a kept
    validation batch."""
    vis = getattr(pl_module, "vis_batch", None)
    if vis is None or trainer.sanity_checking or trainer.current_epoch % every_n_epochs:
        return None
    for logger in trainer.loggers:
        experiment = getattr(logger, "experiment", None)
        if experiment is not None and hasattr(experiment, "add_image"):
            return experiment, vis
    return None


def first_objects(vis: dict, k: int) -> dict:
    """The first ``k`` objects of a kept validation batch (tensors and dicts of tensors sliced, the rest kept)."""
    def cut(value):
        if isinstance(value, torch.Tensor):
            return value[:k]
        if isinstance(value, dict):
            return {key: cut(v) for key, v in value.items()}
        return value
    return {key: cut(value) for key, value in vis.items()}


class PoseImageLogger(L.Callback):
    """After each validation epoch, logs the first validation batch's objects to TensorBoard.

    ``val/boxes``: crops of the RGB frame with the true box (white) and the predicted box (orange);
    ``val/points``: observed object points minus T (blue) and their reconstruction (red), side and top view.

    Args:
        every_n_epochs: log every n-th validation epoch.
        num_objects: how many objects of the first validation batch are drawn.
    """

    def __init__(self, every_n_epochs: int = 1, num_objects: int = 8) -> None:
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.num_objects = max(1, int(num_objects))

    @rank_zero_only
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        target = picture_writer(trainer, pl_module, self.every_n_epochs)
        if target is None:
            return
        writer, vis = target
        vis = first_objects(vis, self.num_objects)
        dataset = trainer.datamodule.val_set
        step = trainer.global_step
        writer.add_image("val/boxes", self.box_panel(vis, dataset), step, dataformats="HWC")
        writer.add_figure("val/points", self.points_figure(vis), step)

    @staticmethod
    def box_panel(vis: dict, dataset) -> np.ndarray:
        """(H, W, 3) uint8: one crop per object, true and predicted boxes drawn (each frame with its own camera:
        BOP images may differ)."""
        tiles = []
        for i, f in enumerate(vis["frame_index"].tolist()):
            K = dataset.frame_camera(f)[0].to(torch.float64)
            image = np.ascontiguousarray(dataset.frames[f].load_color())
            for pose, colour in ((vis["gt"], TRUE_COLOUR), (vis["pred"], PRED_COLOUR)):
                rt = make_rt(pose["R"][i].double(), pose["T"][i].double())
                uv = project_box(rt, pose["size"][i].double(), K).numpy()
                draw_box(image, uv, colour)
            true_uv = project_box(make_rt(vis["gt"]["R"][i].double(), vis["gt"]["T"][i].double()),
                                  vis["gt"]["size"][i].double(), K).numpy()
            tile = crop_around(image, true_uv)
            cv2.putText(tile, vis["class_names"][int(vis["category"][i])], (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                        (255, 255, 0), 1, cv2.LINE_AA)
            tiles.append(tile)
        while len(tiles) % 4:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.concatenate(tiles[r:r + 4], axis=1) for r in range(0, len(tiles), 4)]
        return np.concatenate(rows, axis=0)

    @staticmethod
    def points_figure(vis: dict):
        """Matplotlib figure: observed (object points minus T) vs reconstructed points, per object."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = len(vis["frame_index"])
        fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 4.4), squeeze=False)
        for i in range(n):
            obj = vis["labels"][i] == 1
            observed, recon = vis["recon_target"][i][obj].numpy(), vis["recon"][i][obj].numpy()
            for row, (a, b, name) in enumerate(((0, 1, "x-y"), (0, 2, "x-z"))):
                ax = axes[row, i]
                ax.scatter(observed[:, a], observed[:, b], s=1, c="tab:blue", label="observed - T")
                ax.scatter(recon[:, a], recon[:, b], s=1, c="tab:red", label="reconstructed")
                ax.set_aspect("equal")
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_title(f"{vis['class_names'][int(vis['category'][i])]} {name}", fontsize=7)
        axes[0, 0].legend(fontsize=5, loc="lower left", markerscale=4)
        fig.tight_layout()
        return fig
