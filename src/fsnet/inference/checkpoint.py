"""Self-describing checkpoints: what a checkpoint must carry to be used without its run folder, and reading
one back with one clear error for everything that can be wrong with the file.

Every checkpoint ``fsnet-train`` writes holds, next to Lightning's entries, under :data:`DESCRIPTION_KEY`::

    {"format_version": 1,
     "kind": "pose" | "residual" | "detector",
     "model": <the resolved model config, a plain dict with Hydra _target_ keys>,
     "data": <what inference needs of the data settings>}

``pose``: an :class:`fsnet.models.fsnet_module.FSNetModule` (the whole FS-Net, what inference uses); ``residual``: a
:class:`fsnet.models.residual_module.ResidualModule` (the translation and size residual net alone, no rotation:
it becomes part of a pose checkpoint through ``fsnet-train model.shape_ckpt=... model.residual_ckpt=...``, never
used for inference by itself); ``detector``: a :class:`fsnet.models.detector_module.DetectorModule`.

``data`` of every kind: ``classes``, the data's classes
(:meth:`fsnet.data.components.object_classes.ObjectClasses.to_plain`: names, ids, mean sizes, symmetries; None:
the NOCS categories). ``data`` of a pose or residual checkpoint: ``test_points`` (the test
:class:`fsnet.data.components.points.PointConfig` fields), ``intrinsics`` (``{fx, fy, cx, cy}`` when the run
set them, else None) and ``seed`` (the evaluation sampling seed); of a detector checkpoint: ``image_size``
([H, W] network input). The detector's post-processing thresholds are model settings (``conf_threshold``, ...
in ``model``). Plain values only, so the file still loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from fsnet.data.components.object_classes import ObjectClasses

DESCRIPTION_KEY = "fsnet"
"""Top-level checkpoint key of the description."""
FORMAT_VERSION = 1
"""Version of the description this fsnet writes and reads."""
KINDS: tuple[str, ...] = ("pose", "residual", "detector")
ZIP_MAGIC = b"PK\x03\x04"
"""How a checkpoint file starts (torch.save writes a zip archive)."""
ROLE_NAMES: dict[str, str] = {"pose": "the pose checkpoint", "residual": "the residual checkpoint",
                              "detector": "the detector checkpoint"}
KIND_HINTS: dict[tuple[str, str], str] = {
    ("residual", "pose"): "a residual checkpoint holds only the translation and size network; combine it with a "
                          "shape checkpoint into a pose checkpoint: fsnet-train +experiment=med5 "
                          "model.shape_ckpt=SHAPE.ckpt model.residual_ckpt=RESIDUAL.ckpt train=false",
}
"""What to do with a checkpoint of kind ``[0]`` where one of kind ``[1]`` is expected (appended to the error)."""
RETIRED_MODEL_SETTINGS: dict[str, str] = {
    "vis_objects": "how many objects the validation pictures draw (callbacks.pose_images.num_objects since)",
}
"""Model settings that descriptions of earlier fsnet versions hold and the modules no longer take, none of which
changes what the network computes (each with what it was): left out when a described module is built."""


TEST_TIME_CHOICES: dict[str, tuple[str, str, type]] = {
    "sphere_factor": ("data", "test_points.sphere_factor", float),
    "seg_threshold": ("model", "net.seg_threshold", float),
    "rotation_green_weight": ("model", "rotation_green_weight", float),
    "num_head_points": ("model", "net.num_head_points", int),
    "icp_iterations": ("model", "icp_iterations", int),
    "icp_keep_fraction": ("model", "icp_keep_fraction", float),
    "icp_yaw_steps": ("model", "icp_yaw_steps", int),
    "icp_yaw_step_deg": ("model", "icp_yaw_step_deg", float),
    "icp_select_after": ("model", "icp_select_after", int),
    "icp_gate_start": ("model", "icp_gate_start", float),
    "icp_gate_end": ("model", "icp_gate_end", float),
    "icp_inlier_distance": ("model", "icp_inlier_distance", float),
    "icp_symmetric": ("model", "icp_symmetric", bool),
    "centre": ("data", "test_points.centre", tuple),
}
"""The settings of a pose checkpoint that change no weight, which an evaluation may choose anew on validation
data: name -> (the part of the description, the dotted key in it, the value's type). In a training config each
lives at ``<part>.<key>`` (``data.test_points.sphere_factor``, ``model.net.seg_threshold``, ...). The heads pool
their points by a max, so ``num_head_points`` only says how many of the segmented points they see; the ``icp_*``
choices refine the poses against the objects' models (:class:`fsnet.geometry.icp.IcpRefinement`, instance-level
data only). ``centre`` is a list of names (where the sphere cut is centred, the sources tried in order:
:data:`fsnet.data.components.points.CENTRE_SOURCES`), written ``a,b`` on a command line (:func:`parse_names`)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, not a checkpoint, of an older format or of the wrong kind.
    The message starts with the file's path and says what is wrong."""


@dataclass(frozen=True)
class CheckpointContents:
    """A validated self-describing checkpoint.

    Attributes:
        path: the file.
        kind: one of :data:`KINDS`.
        model: the resolved model config (``_target_`` keys; :func:`build_module` instantiates it).
        data: the data settings of the description (see the module docstring).
        state_dict: the LightningModule's weights.
    """

    path: Path
    kind: str
    model: dict[str, Any]
    data: dict[str, Any]
    state_dict: dict[str, torch.Tensor]


def describe(kind: str, model: Mapping[str, Any], data: Mapping[str, Any]) -> dict[str, Any]:
    """The description a checkpoint of ``kind`` carries under :data:`DESCRIPTION_KEY`.

    Args:
        kind: one of :data:`KINDS`.
        model: the resolved model config as plain containers (``_target_`` keys kept).
        data: the data settings inference needs (plain values).
    """
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    return {"format_version": FORMAT_VERSION, "kind": kind, "model": dict(model), "data": dict(data)}


def module_kind(module_class: type) -> str | None:
    """``'pose'`` for FS-Net's LightningModule (and subclasses), ``'residual'`` for its residual part's,
    ``'detector'`` for the detector's, else None."""
    from fsnet.models.detector_module import DetectorModule
    from fsnet.models.fsnet_module import FSNetModule
    from fsnet.models.residual_module import ResidualModule

    if issubclass(module_class, DetectorModule):
        return "detector"
    if issubclass(module_class, FSNetModule):
        return "pose"
    if issubclass(module_class, ResidualModule):
        return "residual"
    return None


def describe_training_run(model_cfg: Mapping[str, Any], model: Any, datamodule: Any) -> dict[str, Any] | None:
    """The description of the checkpoints a training run writes, from its instantiated module and DataModule;
    None for a module of no :data:`KINDS`.

    Args:
        model_cfg: the resolved ``cfg.model`` as plain containers.
        model: the LightningModule.
        datamodule: the run's DataModule (the pose test point settings, or the detector's input size).
    """
    kind = module_kind(type(model))
    classes = getattr(datamodule, "classes", None)
    classes = None if classes is None else classes.to_plain()
    if kind == "detector":
        return describe("detector", model_cfg, {"image_size": [int(v) for v in datamodule.image_size],
                                                "classes": classes})
    if kind in ("pose", "residual"):
        points = getattr(datamodule, "test_cfg", None)
        return describe(kind, model_cfg, {
            "classes": classes,
            "test_points": None if points is None else dataclasses.asdict(points),
            "intrinsics": getattr(datamodule, "intrinsics", None),
            "seed": int(getattr(datamodule, "seed", 0)),
        })
    return None


def _read(path: Path, map_location: Any) -> Any:
    """``torch.load(weights_only=True)``, every failure turned into a :class:`CheckpointError` that never
    repeats torch's advice to load with ``weights_only=False``."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    with path.open("rb") as f:
        head = f.read(len(ZIP_MAGIC))
    if head != ZIP_MAGIC:  # torch.save (and so Lightning) writes a zip archive
        raise CheckpointError(f"{path}: not a readable checkpoint (no zip archive at its start: corrupted, or not "
                              f"written by torch.save)")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights_only" in str(err) or "Unsupported global" in str(err):
            raise CheckpointError(f"{path}: holds Python objects that a plain checkpoint never contains; not a "
                                  f"checkpoint fsnet-train wrote (refusing to unpickle it)") from None
        raise CheckpointError(f"{path}: corrupted or not a checkpoint (cannot unpickle it)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as err:
        what = "truncated or corrupted" if isinstance(err, (EOFError, zipfile.BadZipFile)) or "Stream" in str(err) \
            or "zip" in str(err).lower() else "unreadable"
        raise CheckpointError(f"{path}: not a readable checkpoint ({what}: {type(err).__name__})") from None
    except Exception as err:  # noqa: BLE001 - any other failure of torch.load means the same to the user
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__})") from None


def _lightning_checkpoint(path: Path, content: Any) -> dict[str, Any]:
    if not isinstance(content, dict) or not isinstance(content.get("state_dict"), Mapping):
        raise CheckpointError(f"{path}: not a Lightning checkpoint (no 'state_dict'); expected a .ckpt file that "
                              f"fsnet-train wrote")
    return content


def _description(path: Path, content: Mapping[str, Any]) -> dict[str, Any] | None:
    description = content.get(DESCRIPTION_KEY)
    if description is None:
        return None
    if not isinstance(description, Mapping):
        raise CheckpointError(f"{path}: '{DESCRIPTION_KEY}' entry is not a description (got "
                              f"{type(description).__name__})")
    version = description.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: description format version {version!r}; this fsnet reads version "
                              f"{FORMAT_VERSION}")
    kind = description.get("kind")
    if kind not in KINDS:
        raise CheckpointError(f"{path}: unknown checkpoint kind {kind!r}; expected one of {KINDS}")
    for key in ("model", "data"):
        if not isinstance(description.get(key), Mapping):
            raise CheckpointError(f"{path}: the description lacks its '{key}' settings")
    return dict(description)


def _check_kind(path: Path, kind: str, expected: str | None, role: str | None) -> None:
    if expected is not None and kind != expected:
        given = role or ROLE_NAMES[expected]
        hint = KIND_HINTS.get((kind, expected))
        raise CheckpointError(f"{path}: is a {kind} checkpoint but was given as {given} (expected a {expected} "
                              f"checkpoint){'; ' + hint if hint else ''}")


def load_checkpoint(path: str | Path, kind: str | None = None, role: str | None = None,
                    map_location: Any = "cpu") -> CheckpointContents:
    """Read and validate a self-describing checkpoint.

    Args:
        path: the ``.ckpt`` file.
        kind: the kind the caller needs (one of :data:`KINDS`) or None for any.
        role: how the caller names the argument in errors (e.g. ``'--pose'``); default: "the pose checkpoint".
        map_location: ``torch.load``'s.

    Raises:
        CheckpointError: the file is missing, corrupted or truncated, not a checkpoint, holds arbitrary Python
            objects, lacks the description (written by an fsnet before self-describing checkpoints), has
            another format version, or is of another kind.
    """
    path = Path(path)
    content = _lightning_checkpoint(path, _read(path, map_location))
    description = _description(path, content)
    if description is None:
        raise CheckpointError(f"{path}: has no '{DESCRIPTION_KEY}' description: written by an fsnet older than "
                              f"self-describing checkpoints (format version {FORMAT_VERSION}); test it with "
                              f"fsnet-train train=false and the run's config, or train it again")
    _check_kind(path, description["kind"], kind, role)
    return CheckpointContents(path, description["kind"], dict(description["model"]), dict(description["data"]),
                              dict(content["state_dict"]))


def check_training_checkpoint(path: str | Path, kind: str | None) -> None:
    """Validate the checkpoint ``fsnet-train`` resumes or tests (``ckpt_path``) before anything is built:
    readable, a Lightning checkpoint and, where it is described, of the kind the run trains. A checkpoint
    without a description (an older fsnet's) is accepted here, the run's config describes it.

    Raises:
        CheckpointError: as :func:`load_checkpoint`, except for a missing description.
    """
    path = Path(path)
    content = _lightning_checkpoint(path, _read(path, "cpu"))
    description = _description(path, content)
    if description is not None:
        _check_kind(path, description["kind"], kind, "ckpt_path")


FLAG_WORDS: dict[str, bool] = {"true": True, "false": False, "1": True, "0": False}
"""How a command line writes a flag (any case)."""


def parse_flag(text: str) -> bool:
    """A flag's value on a command line (:data:`FLAG_WORDS`); ValueError for anything else."""
    if text.lower() not in FLAG_WORDS:
        raise ValueError(f"expected true or false, got {text!r}")
    return FLAG_WORDS[text.lower()]


def parse_names(text: str) -> tuple[str, ...]:
    """A list of names on a command line, comma separated (``box_median,box_centre``); ValueError if empty."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ValueError(f"expected names separated by commas, got {text!r}")
    return names


def test_time_presets() -> list[str]:
    """The names of the sets of test-time choices in ``conf/test_time/`` (fsnet-eval's ``+test_time=NAME``)."""
    from fsnet.utils.config import CONFIG_DIR

    return sorted(p.stem for p in (CONFIG_DIR / "test_time").glob("*.yaml"))


def test_time_preset(name: str) -> dict[str, Any]:
    """The test-time choices of ``conf/test_time/<name>.yaml`` as a mapping for :func:`with_test_time_choices`
    (lists as tuples). KeyError for a name that is not there."""
    from omegaconf import OmegaConf

    from fsnet.utils.config import CONFIG_DIR

    path = CONFIG_DIR / "test_time" / f"{name}.yaml"
    if not path.is_file():
        raise KeyError(name)
    values = OmegaConf.to_container(OmegaConf.load(path))
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def parse_test_time_choices(items: Sequence[str], option: str = "test-time choices") -> dict[str, Any]:
    """``NAME=VALUE`` items (a command line's; a number, true / false for a flag, ``a,b`` for a list of names)
    and names of :func:`test_time_presets` as a mapping for :func:`with_test_time_choices`, which checks the
    names and the whole numbers. Later items win over earlier ones: ``linemod_icp icp_iterations=50``.

    Raises:
        ValueError: an item that is neither ``NAME=VALUE`` nor a preset (the message starts with ``option``).
    """
    choices: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep and item in test_time_presets():
            choices.update(test_time_preset(item))
            continue
        kind = TEST_TIME_CHOICES.get(name, ("", "", float))[2]
        try:
            if not sep:
                raise ValueError
            if kind is tuple:
                choices[name] = parse_names(value)
            else:
                choices[name] = float(parse_flag(value)) if value.lower() in FLAG_WORDS else float(value)
        except ValueError:
            raise ValueError(f"{option}: expected NAME=NUMBER (or NAME=true/false, NAME=a,b for a list, or one of "
                             f"the presets {test_time_presets()}), got {item!r}") from None
    return choices


def with_test_time_choices(checkpoint: CheckpointContents, choices: Mapping[str, Any]) -> CheckpointContents:
    """The checkpoint with some of its :data:`TEST_TIME_CHOICES` replaced in its description (a value of None
    keeps the recorded one); the file is not touched. The values are checked where they are used (the module's
    and the point settings' own checks).

    Raises:
        ValueError: a name that is not a test-time choice, a fraction for a count, or a number for a flag.
    """
    unknown = sorted(set(choices) - set(TEST_TIME_CHOICES))
    if unknown:
        raise ValueError(f"test-time choices: unknown {unknown}; expected some of {list(TEST_TIME_CHOICES)}")
    parts = {"model": copy.deepcopy(checkpoint.model), "data": copy.deepcopy(checkpoint.data)}
    for name, value in choices.items():
        if value is None:
            continue
        part, key, kind = TEST_TIME_CHOICES[name]
        if kind is int:
            if isinstance(value, bool) or not float(value).is_integer():
                raise ValueError(f"test-time choice {name}: expected a whole number, got {value!r}")
            value = int(value)
        elif kind is bool:
            if value not in (0, 1):  # True, False, 1.0 and 0.0 from a command line
                raise ValueError(f"test-time choice {name}: expected true/false (1/0), got {value!r}")
            value = bool(value)
        elif kind is tuple:
            if not isinstance(value, (str, Sequence)):
                raise ValueError(f"test-time choice {name}: expected a list of names, got {value!r}")
            value = list(parse_names(value) if isinstance(value, str) else (str(v) for v in value))
        *path, leaf = key.split(".")
        node = parts[part]
        for step in path:
            if not isinstance(node.get(step), dict):
                raise CheckpointError(f"{checkpoint.path}: its description has no {part}.{key} to set {name}")
            node = node[step]
        node[leaf] = value
    return dataclasses.replace(checkpoint, model=parts["model"], data=parts["data"])


def build_module(checkpoint: CheckpointContents) -> Any:
    """The LightningModule the checkpoint describes, with its weights, in eval mode (on the CPU).

    Raises:
        CheckpointError: the model config does not instantiate, or the weights do not fit it.
    """
    from hydra.utils import instantiate

    model = {k: v for k, v in checkpoint.model.items() if k not in RETIRED_MODEL_SETTINGS}
    try:
        module = instantiate(model, _convert_="all")
    except Exception as err:  # noqa: BLE001 - the description is the file's, so is the error
        cause = err.__cause__ or err  # Hydra's own message only names the target; its cause says what failed
        first = str(cause).splitlines()[0] if str(cause) else ""
        raise CheckpointError(f"{checkpoint.path}: its model description does not build "
                              f"({type(cause).__name__}: {first})") from None
    classes = checkpoint.data.get("classes")
    if classes is not None:
        try:
            module.classes = ObjectClasses.from_plain(classes)
        except ValueError as err:
            raise CheckpointError(f"{checkpoint.path}: bad class description ({err})") from None
    try:
        module.load_state_dict(checkpoint.state_dict)
    except RuntimeError as err:
        first = str(err).splitlines()[0] if str(err) else ""
        raise CheckpointError(f"{checkpoint.path}: the weights do not fit the described network ({first})") from None
    return module.eval()
