"""The project's synthetic RGB-D data in the NOCS layout (category level) or the BOP layout (instance level):
shapes and objects, scenes, renderer, sensor effects, per-format labels and files, frames, and the dataset
run (config, workers, output folder)."""

from fsnet.synth.config import SynthConfig
from fsnet.synth.generate import generate_dataset
from fsnet.synth.render import Camera, Light, PlaneTexture, RenderOutput, SceneObject, TablePlane, render
from fsnet.synth.sensor import DepthSensorConfig, apply_depth_effects, quantise_depth
from fsnet.synth.shape_library import ShapeLibrary, export_obj, save_shape_gallery
from fsnet.synth.shapes import CATEGORY_BUILDERS, make_model, make_shape, normalise_mesh

__all__ = [name for name in dir() if not name.startswith("_")]
