"""TensorBoard pictures of the detector: predicted and true 2D boxes on validation images."""

from __future__ import annotations

import cv2
import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_only

from fsnet.callbacks.pose_images import picture_writer
from fsnet.constants import CATEGORIES

TRUE_COLOUR = (255, 255, 255)
CLASS_COLOURS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180))


def draw_detections(image: torch.Tensor, boxes: torch.Tensor, labels: torch.Tensor, scores: torch.Tensor | None,
                    true_boxes: torch.Tensor | None = None, min_score: float = 0.25) -> np.ndarray:
    """An RGB uint8 picture: true boxes (thin, white) and predictions with a score >= ``min_score``
    (coloured by class, labelled with class name and score).

    Args:
        image: (3, H, W) float RGB in [0, 1].
        boxes: (N, 4) xyxy pixels of that image; labels: (N,) class indices; scores: (N,) or None.
        true_boxes: (G, 4) xyxy pixels or None.
    """
    picture = np.ascontiguousarray((image.clamp(0, 1).permute(1, 2, 0).numpy() * 255).astype(np.uint8))
    for box in ([] if true_boxes is None else true_boxes.tolist()):
        cv2.rectangle(picture, (int(box[0]), int(box[1])), (int(box[2]), int(box[3])), TRUE_COLOUR, 1)
    for i, box in enumerate(boxes.tolist()):
        score = 1.0 if scores is None else float(scores[i])
        if score < min_score:
            continue
        label = int(labels[i])
        colour = CLASS_COLOURS[label % len(CLASS_COLOURS)]
        x1, y1 = int(box[0]), int(box[1])
        cv2.rectangle(picture, (x1, y1), (int(box[2]), int(box[3])), colour, 2)
        name = CATEGORIES[label] if label < len(CATEGORIES) else str(label)
        cv2.putText(picture, f"{name} {score:.2f}", (x1, max(y1 - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour,
                    1, cv2.LINE_AA)
    return picture


class DetectionImageLogger(L.Callback):
    """After each validation epoch, logs the first validation images with their detections
    (``val/detections``, one picture per image side by side).

    Args:
        every_n_epochs: log every n-th validation epoch.
        min_score: predictions below this score are not drawn.
        num_images: how many images of the first validation batch are drawn.
    """

    def __init__(self, every_n_epochs: int = 1, min_score: float = 0.25, num_images: int = 4) -> None:
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.min_score = float(min_score)
        self.num_images = max(1, int(num_images))

    @rank_zero_only
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        target = picture_writer(trainer, pl_module, self.every_n_epochs)
        if target is None:
            return
        writer, vis = target
        pictures = [draw_detections(image, pred["input_boxes"], pred["labels"], pred["scores"], gt[:, 1:],
                                    self.min_score)
                    for image, pred, gt in zip(vis["images"][:self.num_images], vis["pred"], vis["gt"],
                                               strict=False)]
        if pictures:
            writer.add_image("val/detections", np.concatenate(pictures, axis=1), trainer.global_step,
                             dataformats="HWC")
