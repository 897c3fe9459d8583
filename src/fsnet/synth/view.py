"""One view of a scene, rendered and passed through the depth sensor model: what every output format labels.

:func:`render_view` draws the light, renders colour, depth, instance ids and model coordinates of all objects
(distractors included) with the z-buffer renderer of :mod:`fsnet.synth.render`, applies the sensor model of
:mod:`fsnet.synth.sensor` and optional colour noise, and counts the visible pixels per instance. The formats
(:mod:`fsnet.synth.nocs_output`, :mod:`fsnet.synth.bop_output`) turn the result into their labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsnet.synth.config import SynthConfig
from fsnet.synth.render import Camera, Light, RenderOutput, SceneObject, render
from fsnet.synth.render_parts import HANDLE_LABEL, RenderPart, model_parts
from fsnet.synth.scene import Scene
from fsnet.synth.sensor import apply_depth_effects


@dataclass(frozen=True, eq=False)
class RenderedView:
    """A rendered view before labelling.

    Attributes:
        camera: the camera (intrinsics and image size).
        table_to_camera: (4, 4) float64 extrinsics of the view.
        rendered: the raw render (depth in metres, all instances including distractors).
        color_rgb: (H, W, 3) uint8 colour (with colour noise when configured).
        depth_mm: (H, W) uint16 millimetres after the sensor model (0 = missing).
        visible_px: (N + 2,) int64 visible pixels per ``instance id + 1`` (index 0: empty, 1: the table).
        handle_px: (N + 2,) int64 the same, counting only mug handle faces.
        objects: instance id -> the :class:`SceneObject` parts it was rendered from (camera pose set).
    """

    camera: Camera
    table_to_camera: np.ndarray
    rendered: RenderOutput
    color_rgb: np.ndarray
    depth_mm: np.ndarray
    visible_px: np.ndarray
    handle_px: np.ndarray
    objects: dict[int, list[SceneObject]]

    def visible(self, instance_id: int) -> int:
        """Visible pixels of one instance."""
        return int(self.visible_px[instance_id + 1])


def render_view(cfg: SynthConfig, scene: Scene, table_to_camera: np.ndarray, rng: np.random.Generator,
                parts_cache: dict[str, list[RenderPart]] | None = None) -> RenderedView:
    """Render one view of a scene and simulate the sensor.

    Args:
        cfg: supplies the camera, sensor model and shading settings.
        scene: the arrangement.
        table_to_camera: (4, 4) extrinsics (e.g. from :func:`fsnet.synth.scene.sample_view`).
        rng: source of the light, sensor noise and colour noise.
        parts_cache: optional model name -> render parts cache (annotated models only).

    Returns:
        The view.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    T = np.asarray(table_to_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"table_to_camera: expected a (4, 4) rigid transform, got shape {T.shape}")
    camera = cfg.camera.camera()
    light_rng, sensor_rng, noise_rng = (np.random.default_rng(s) for s in
                                        rng.integers(0, 2**63 - 1, size=3, dtype=np.int64))
    objects: dict[int, list[SceneObject]] = {}
    for obj in scene.all_objects:
        key = obj.name
        if parts_cache is not None and not obj.is_distractor and key in parts_cache:
            parts = parts_cache[key]
        else:
            parts = model_parts(obj, cfg.smooth_shading, cfg.crease_angle_deg)
            if parts_cache is not None and not obj.is_distractor:
                parts_cache[key] = parts
        pose = T @ obj.pose
        objects[obj.instance_id] = [
            SceneObject(vertices=part.vertices, faces=part.faces, instance_id=obj.instance_id, pose=pose,
                        attributes=part.vertices, color=tuple(obj.part_colors[part.part]),
                        face_labels=part.labels, vertex_normals=part.normals)
            for part in parts]
    out = render([o for parts in objects.values() for o in parts], camera, scene.table_plane(T),
                 Light.random(light_rng), background_color=scene.background_color)

    # Visible pixels per instance (index id + 1: -1 is empty, 0 the table).
    n_ids = len(scene.all_objects) + 2
    key_img = (out.instance + 1).ravel()
    counts = np.bincount(key_img, minlength=n_ids)
    handle_counts = np.bincount(key_img[out.face_label.ravel() == HANDLE_LABEL], minlength=n_ids)

    depth_mm = apply_depth_effects(out.depth, out.normals, camera.K, sensor_rng, cfg.sensor_config())
    color = out.color
    if cfg.color_noise_std > 0:
        noise = noise_rng.standard_normal(color.shape, dtype=np.float32) * np.float32(cfg.color_noise_std)
        color = np.clip(color.astype(np.float32) + noise, 0.0, 255.0)
        color = np.rint(color).astype(np.uint8)
    return RenderedView(camera=camera, table_to_camera=T, rendered=out, color_rgb=color, depth_mm=depth_mm,
                        visible_px=counts, handle_px=handle_counts, objects=objects)
