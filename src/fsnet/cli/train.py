"""``fsnet-train``: train and evaluate FS-Net or its 2D detector (Hydra app, ``conf/train.yaml``).

Examples::

    fsnet-train +experiment=med5                          # synthetic default (generated when missing)
    fsnet-train +experiment=med5 +schedule=demo_cpu       # the small CPU run of `make demo`
    fsnet-train data=nocs data.root=/path/to/NOCS trainer=gpu
    fsnet-train -m +experiment=med1,med2,med3,med4,med5   # the ablation sweep
    fsnet-train ckpt_path=logs/med5/runs/<time>/checkpoints/last.ckpt   # resume
    fsnet-train +experiment=detector_tiny +schedule=detector_long_cpu  # the 2D detector (writes detections)
    fsnet-train +experiment=med5 train=false ckpt_path=.../last.ckpt \
        data.test_boxes=detections data.detections=.../detections_test.json   # pose on detector boxes
    fsnet-train +experiment=shape                                           # two stages: the shape part,
    fsnet-train +experiment=residual model.shape_ckpt=SHAPE.ckpt            # the residual part on its masks,
    fsnet-train +experiment=med5 model.shape_ckpt=SHAPE.ckpt model.residual_ckpt=RESIDUAL.ckpt train=false
                                                                            # both as one network, tested
"""

from __future__ import annotations

import os

# Before torch loads: idle OpenMP threads spin at every barrier by default, and with DataLoader workers (or
# anything else) on the same cores a training step becomes ~10x slower; passive waiting costs ~5 % when idle.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf, open_dict  # noqa: E402

from fsnet.utils.config import CONFIG_DIR, compose_app_config  # noqa: E402


def dataset_markers() -> tuple[str, ...]:
    """What makes a folder a dataset fsnet reads: the NOCS layout's frame folder, a BOP folder's models."""
    from fsnet.formats.bop.paths import MODELS_DIR, MODELS_INFO_FILE
    from fsnet.formats.nocs import SUBSET_DIR

    return (SUBSET_DIR, f"{MODELS_DIR}/{MODELS_INFO_FILE}")


def ensure_data(cfg: DictConfig) -> None:
    """Make sure ``data.root`` holds a dataset before anything is built.

    Generation happens only for data configs that say how to generate their dataset (``data.generate``: the
    synthetic defaults), and only into an absent or empty folder, or to complete a generation that was
    interrupted (the dataset card says ``complete: false``; generation is deterministic and resumes). Any other
    missing dataset is an error naming the path, so a typo in ``data.root`` is never filled with synthetic data.
    """
    root = Path(cfg.data.root)
    generate = cfg.data.get("generate")
    from fsnet.formats.dataset_card import generator_card

    card = generator_card(root)
    markers = dataset_markers()
    present = any((root / marker).exists() for marker in markers)
    resume = card is not None and card.get("complete") is False
    if present and not (resume and generate is not None):
        return  # the reader checks the rest (an incomplete real dataset is its to refuse)
    if generate is None:
        expected = " or ".join(str(root / m) for m in markers)
        raise FileNotFoundError(f"data.root={root}: no dataset there (expected {expected}); check the path")
    if not resume and root.exists() and any(root.iterdir()):
        raise FileExistsError(f"data.root={root}: the folder is not empty but holds no dataset; fsnet-train "
                              "generates the synthetic default only into an absent or empty folder: empty it or "
                              "point data.root elsewhere")
    from fsnet.synth.generate import generate_dataset

    what = "completing the interrupted generation of" if resume else "generating"
    print(f"fsnet-train: {root}: {what} the synthetic default (fsnet-synth +preset={generate.preset})",
          file=sys.stderr)
    from fsnet.synth.refusal import DatasetExistsError

    try:
        generate_dataset(compose_app_config("synth", [f"+preset={generate.preset}", f"root={root}",
                                                      f"resume={str(resume).lower()}",
                                                      *generate.get("overrides", [])]))
    except DatasetExistsError as err:  # worded in fsnet-train's terms, not fsnet-synth's options
        raise FileExistsError(err.worded("fsnet-train")) from None


def datamodule_config(cfg: DictConfig) -> dict[str, Any]:
    """``cfg.data`` as the DataModule's keyword arguments: plain containers (checkpoints load weights_only),
    without the generation settings, which are fsnet-train's."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    data.pop("generate", None)
    return data


CLASS_COUNT_KEYS: tuple[str, ...] = ("num_categories", "num_classes")
"""The network arguments that hold the number of classes (FS-Net's one-hot, the detector's outputs)."""


def set_classes_from_data(cfg: DictConfig, datamodule: Any) -> None:
    """Give the network as many classes as the data holds (``model.net.num_categories`` / ``num_classes``, in
    ``cfg`` itself, so that whatever records the config records it)."""
    classes = getattr(datamodule, "classes", None)
    net = cfg.model.get("net")
    if classes is None or net is None:
        return
    key = next((k for k in CLASS_COUNT_KEYS if k in net), CLASS_COUNT_KEYS[0])
    with open_dict(cfg):
        net[key] = len(classes)


TEST_CHECKPOINTS = ("best", "last")
COMBINED_CHECKPOINT = "combined.ckpt"
"""What a ``train=false`` run whose weights came from part checkpoints saves them as (one pose checkpoint, in the
run's checkpoint folder), after its test."""


def resume_checkpoint(cfg: DictConfig) -> str | None:
    """``ckpt_path``, with ``last`` meaning this run folder's ``last.ckpt`` when it exists (a requeued cluster job
    resumes; a fresh one starts from scratch)."""
    path = cfg.get("ckpt_path")
    if path != "last":
        return path
    last = Path(cfg.callbacks.model_checkpoint.dirpath) / "last.ckpt"
    return str(last) if last.is_file() else None


def monitored_value(trainer) -> float | None:
    """The best value of the checkpoint callback's monitored metric (what a Hydra sweeper optimises)."""
    score = getattr(trainer.checkpoint_callback, "best_model_score", None)
    return None if score is None else float(score)


def train(cfg: DictConfig) -> dict[str, Any]:
    """Fit (optionally resuming) and test, then write the run's ``metrics.json``
    (:mod:`fsnet.reporting.run_metrics`). Returns the module's last validation/test results and, under
    ``"monitored"``, the best monitored validation value."""
    import time

    import lightning as L
    from hydra.utils import instantiate

    from fsnet.callbacks.checkpoint_description import CheckpointDescription
    from fsnet.inference.checkpoint import describe_training_run
    from fsnet.reporting.run_metrics import run_document, write_run_metrics

    started = time.perf_counter()

    test_ckpt = cfg.get("test_ckpt", "best")
    if test_ckpt not in TEST_CHECKPOINTS:  # before the training, not after it
        raise ValueError(f"test_ckpt: expected one of {TEST_CHECKPOINTS}, got {test_ckpt!r}")
    check_model_choice(cfg)
    check_checkpoint_argument(cfg)
    if cfg.get("retain_freed_memory", False):
        from fsnet.utils.allocator import retain_freed_memory

        retain_freed_memory()
    L.seed_everything(cfg.seed, workers=True)
    ensure_data(cfg)
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    set_classes_from_data(cfg, datamodule)
    model = instantiate(cfg.model, _convert_="all")
    from_parts = start_from_part_checkpoints(cfg, model, datamodule)
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    description = describe_training_run(OmegaConf.to_container(cfg.model, resolve=True), model, datamodule)
    if description is not None:  # every checkpoint carries what inference needs (fsnet.inference.checkpoint)
        callbacks.append(CheckpointDescription(description))
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    if cfg.train:
        trainer.fit(model, datamodule=datamodule, ckpt_path=resume_checkpoint(cfg))
    if cfg.test:
        tested = checkpoint_to_test(cfg, trainer)
        trainer.test(model, datamodule=datamodule, ckpt_path=tested, verbose=False)
        print("\n" + model.format_results("test"))
        if from_parts and not cfg.train:  # the tested combination, as one checkpoint
            tested = str(Path(cfg.callbacks.model_checkpoint.dirpath) / COMBINED_CHECKPOINT)
            trainer.save_checkpoint(tested, weights_only=False)  # with the callbacks: the description
            print(f"wrote {tested}")
        if trainer.is_global_zero:
            resolved = {key: OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
                        for key, value in cfg.items() if key != "hydra"}  # hydra: only resolvable in the app
            document = run_document(resolved, model, trainer, tested,
                                    time.perf_counter() - started, overrides=task_overrides())
            print(f"wrote {write_run_metrics(cfg.paths.output_dir, document)}")
    return {**model.last_results, "monitored": monitored_value(trainer)}


def task_overrides() -> list[str]:
    """The command line's overrides inside a Hydra app (empty outside one: tests, notebooks)."""
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def check_model_choice(cfg: DictConfig) -> None:
    """An experiment that trains one LightningModule (``requires_module``, e.g. ``+experiment=residual``) refuses
    a ``model=`` of another: a command-line ``model=`` beats the experiment's own choice in Hydra, and would
    silently train the other module under the experiment's name."""
    required = cfg.get("requires_module")
    if required and cfg.model._target_ != required:
        raise ValueError(f"this experiment ({cfg.get('task_name')}) trains {required}, but model= chose "
                         f"{cfg.model._target_}: give a model config of that module")


def check_checkpoint_argument(cfg: DictConfig) -> None:
    """Before anything is built: ``train=false`` needs ``ckpt_path``, or every part checkpoint of a module whose
    weights can come from parts (else the test would score random weights); a given checkpoint, and every
    checkpoint the model config names (the module's ``CHECKPOINT_ARGUMENTS``), must be readable and of the kind
    expected (one clear error otherwise)."""
    from hydra.utils import get_class

    from fsnet.inference.checkpoint import check_training_checkpoint, load_checkpoint, module_kind

    module_class = get_class(cfg.model._target_)
    ckpt_path = cfg.get("ckpt_path")
    parts = getattr(module_class, "PART_CHECKPOINTS", {})
    if not cfg.train and cfg.test and not ckpt_path and not (parts and all(cfg.model.get(a) for a in parts.values())):
        given = f" (or all of {', '.join(f'model.{a}' for a in parts.values())})" if parts else ""
        raise ValueError(f"train=false tests a trained model: give its checkpoint with ckpt_path=PATH{given} "
                         "(without one the test would score randomly initialised weights)")
    if ckpt_path:
        check_training_checkpoint(ckpt_path, module_kind(module_class))
    for argument, kind in getattr(module_class, "CHECKPOINT_ARGUMENTS", {}).items():
        if cfg.model.get(argument):
            load_checkpoint(cfg.model[argument], kind, role=f"model.{argument}")


def start_from_part_checkpoints(cfg: DictConfig, model: Any, datamodule: Any) -> list[str]:
    """A run that does not resume (no ``ckpt_path``) starts the parts of a module that can take them from part
    checkpoints (``load_part_checkpoints``: FSNetModule's ``model.shape_ckpt``, ``model.residual_ckpt``) from
    them; returns the parts loaded."""
    load = getattr(model, "load_part_checkpoints", None)
    if load is None or resume_checkpoint(cfg) is not None:
        return []
    loaded = load(getattr(datamodule, "classes", None))
    if loaded:
        print(f"fsnet-train: the {' and '.join(loaded)} part(s) from their checkpoints", file=sys.stderr)
    return loaded


def checkpoint_to_test(cfg: DictConfig, trainer) -> str | None:
    """The weights the test uses: without training ``ckpt_path``'s; after training the best checkpoint by the
    monitored metric (``test_ckpt=best``; the final weights when there is none) or the final weights
    (``test_ckpt=last``). None means the weights in memory, the final ones."""
    if not cfg.train:
        return resume_checkpoint(cfg)
    if cfg.get("test_ckpt", "best") == "last":
        return None
    return getattr(trainer.checkpoint_callback, "best_model_path", "") or None


@hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    """Returns the best monitored validation value, which Hydra sweepers (e.g. Optuna) optimise. A bad
    checkpoint or data folder ends in one line naming it (exit status 2)."""
    from fsnet.callbacks.signal_stop import StoppedBySignal
    from fsnet.formats.nocs.layout import IncompleteDatasetError
    from fsnet.inference.checkpoint import CheckpointError
    from fsnet.synth.stop import GenerationStopped

    try:
        return train(cfg)["monitored"]
    except (CheckpointError, IncompleteDatasetError, FileNotFoundError, FileExistsError) as err:
        print(f"fsnet-train: error: {err}", file=sys.stderr)
        sys.exit(2)
    except StoppedBySignal as stop:  # SIGTERM / SIGINT: a checkpoint is written, the test skipped
        print(f"fsnet-train: {stop}", file=sys.stderr)
        sys.exit(stop.exit_status)
    except GenerationStopped as stop:  # while generating data.root: the same command resumes the generation
        print(f"fsnet-train: stopped on {stop.signal_name} while generating data.root={stop.root} ({stop.done} of "
              f"{stop.total} frames); run the same command again to complete it", file=sys.stderr)
        sys.exit(stop.exit_status)


if __name__ == "__main__":
    main()
