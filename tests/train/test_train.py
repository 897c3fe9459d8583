"""fsnet-train: experiments compose and instantiate, a run trains, seeds repeat, resuming is exact."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate

from fsnet.cli.train import datamodule_config, train
from fsnet.constants import CATEGORIES
from fsnet.utils.config import CONFIG_DIR, compose_config

DETECTOR_EXPERIMENTS = ("detector", "detector_tiny")  # composed and run in test_detector.py
EXPERIMENTS = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml") if p.stem not in DETECTOR_EXPERIMENTS)
# The paper's ablation table: (3DGC, DEF, OPR, DR).
ABLATION = {"g2l": (0, 1, 0, 0), "g2l_dr": (0, 1, 0, 1), "med1": (1, 1, 0, 0), "med2": (1, 1, 1, 0),
            "med3": (1, 1, 0, 1), "med4": (1, 0, 1, 1), "med5": (1, 1, 1, 1)}


def test_every_ablation_has_an_experiment():
    assert set(ABLATION) <= set(EXPERIMENTS)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_instantiates_and_sets_the_switches(make_cfg, name):
    cfg = make_cfg(f"+experiment={name}")
    model = instantiate(cfg.model, _convert_="all")
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    if name in ABLATION:
        gc3d, deform, opr, dr = ABLATION[name]
        assert model.net.encoder_kind == ("3dgc" if gc3d else "pointnet")
        assert model.net.rotation_kind == ("decoupled" if dr else "g2l")
        assert (model.loss.weights["rec"] > 0) == bool(opr)
        assert datamodule.augment_cfg.deform == bool(deform)
    assert cfg.task_name == name


def test_experiment_needs_the_plus_and_paper_defaults():
    cfg = compose_config("train", ["+experiment=med5"])
    assert list(cfg.model.loss[k] for k in ("seg", "rec", "rot", "res")) == [0.001, 1.0, 0.001, 1.0]
    assert cfg.model.optimizer.lr == 1e-3 and cfg.model.scheduler.step_size == 10
    assert cfg.model.scheduler.gamma == 0.5 and cfg.trainer.max_epochs == 50
    with pytest.raises(ConfigCompositionException):
        compose_config("train", ["experiment=med5"])


def test_fast_dev_run_trains_validates_and_tests_on_the_network_predictions_of_every_test_frame(make_cfg,
                                                                                             monkeypatch):
    # fast_dev_run: one training step, one validation and one test batch. Spies record the weights at the
    # start of training, the trainer and model that test, and every NocsPoseMAP update.
    import lightning as L
    import numpy as np

    from fsnet.geometry.boxes import make_rt
    from fsnet.metrics.nocs_map import NocsPoseMAP, headline
    from fsnet.models.fsnet_module import FSNetModule
    from fsnet.models.prediction import predict_pose

    seen, updates = {}, []
    real_test, real_update = L.Trainer.test, NocsPoseMAP.update

    def train_start(self):  # after the module's setup
        seen["initial"] = {k: v.detach().clone() for k, v in self.named_parameters()}

    def test(self, model, *args, **kwargs):
        seen.update(trainer=self, model=model)
        return real_test(self, model, *args, **kwargs)

    def update(self, preds, targets):
        updates.append((self, preds, targets))
        return real_update(self, preds, targets)

    monkeypatch.setattr(FSNetModule, "on_train_start", train_start)
    monkeypatch.setattr(L.Trainer, "test", test)
    monkeypatch.setattr(NocsPoseMAP, "update", update)
    cfg = make_cfg("+experiment=med5", "debug=fdr")
    results = train(cfg)
    trainer, model = seen["trainer"], seen["model"]
    # The optimiser stepped: one step, and the weights moved (not only BatchNorm's running statistics).
    assert trainer.global_step == 1
    assert not all(torch.equal(seen["initial"][k], v) for k, v in model.named_parameters())
    assert all(torch.isfinite(v) for k, v in trainer.callback_metrics.items() if "loss" in k)
    # The test metric saw every test frame's ground truth (also of the frames no test batch reached) ...
    ((_, preds, targets),) = [(m, p, t) for m, p, t in updates if m is model.metrics["test"]["exact"]]
    test_set = trainer.datamodule.test_set
    assert len(targets) == len(test_set.frames)
    expected_gt = [test_set.frame_targets(f)["class_ids"].tolist() for f in range(len(test_set.frames))]
    assert [np.asarray(t["class_ids"]).tolist() for t in targets] == expected_gt
    # ... and, as predictions, the network's poses of the one test batch, frame by frame.
    batch = next(iter(trainer.datamodule.test_dataloader()))
    with torch.no_grad():
        pose = predict_pose(model.eval()(batch), batch["category"], batch["mean_size"], "svd")
    expected = make_rt(pose["R"], pose["T"]).numpy()
    frames = batch["frame_index"].tolist()
    for f, pred in enumerate(preds):
        rows = [i for i, g in enumerate(frames) if g == f]
        assert len(pred["class_ids"]) == len(rows)
        if rows:
            np.testing.assert_allclose(np.asarray(pred["RTs"]), expected[rows], atol=1e-6)
            assert list(pred["class_ids"]) == (batch["category"][rows] + 1).tolist()
    assert sum(len(p["class_ids"]) for p in preds) == len(batch["category"]) > 0
    # The reported table is the metric of exactly these inputs: a number for each class with test ground truth,
    # 0 for those with neither ground truth nor prediction (the NOCS script's convention).
    metric = NocsPoseMAP(iou_mode="exact")
    metric.update(preds, targets)
    table, recomputed = results["test"]["exact"], headline(metric.compute())
    for key, row in table.items():
        for name, value in row.items():
            assert value == recomputed[key][name] or (np.isnan(value) and np.isnan(recomputed[key][name]))
    present = {c for classes in expected_gt for c in classes}
    assert set(batch["category"].tolist()) <= {c - 1 for c in present}
    for c, name in enumerate(CATEGORIES, start=1):
        assert (table["IoU25"][name] == table["IoU25"][name]) if c in present else table["IoU25"][name] == 0.0


def _weights_after(cfg) -> dict[str, torch.Tensor]:
    import lightning as L

    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    model = instantiate(cfg.model, _convert_="all")
    callbacks = [instantiate(c) for c in cfg.callbacks.values() if c is not None]
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=False)
    trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    return {k: v.clone() for k, v in model.state_dict().items()}


SHORT = ("+experiment=med5", "trainer.max_epochs=2", "trainer.limit_train_batches=3",
         "trainer.limit_val_batches=1", "trainer.num_sanity_val_steps=0", "test=false")


def test_same_seed_same_run_different_seed_different_run(make_cfg):
    a = _weights_after(make_cfg(*SHORT))
    b = _weights_after(make_cfg(*SHORT))
    c = _weights_after(make_cfg(*SHORT, "seed=7"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a if a[k].is_floating_point())


def test_resume_from_last_checkpoint_reaches_the_same_state(make_cfg, tmp_path):
    # Every source of randomness stays on (box jitter, cut centre, point sampling, augmentation, pooling);
    # step_size=1 makes the LR scheduler's state matter too.
    short = (*SHORT, "model.scheduler.step_size=1")
    straight = _weights_after(make_cfg(*short))
    after_first = _weights_after(make_cfg(*short, "trainer.max_epochs=1",
                                          f"callbacks.last_checkpoint.dirpath={tmp_path / 'ck'}"))
    last = tmp_path / "ck" / "last.ckpt"
    checkpoint = torch.load(last, weights_only=True)
    assert all(torch.equal(checkpoint["state_dict"][k], after_first[k]) for k in after_first)
    assert checkpoint["epoch"] == 0 and "rng_states" in checkpoint and checkpoint["lr_schedulers"]
    resumed = _weights_after(make_cfg(*short, f"ckpt_path={last}"))
    assert not all(torch.equal(after_first[k], resumed[k]) for k in after_first)  # it did train on
    differ = [k for k in straight if not torch.equal(straight[k], resumed[k])]
    assert not differ, f"the resumed run ends with other values in {len(differ)} tensors, e.g. {differ[:3]}"


def test_last_checkpoint_is_the_last_epoch_even_when_the_best_is_older(make_cfg, tmp_path):
    # monitor=step, mode=min: the first epoch stays the best one, later epochs never improve on it. Only the
    # best checkpoint's folder is set: last.ckpt must follow it.
    ck = tmp_path / "ck"
    _weights_after(make_cfg(*SHORT, "callbacks.model_checkpoint.monitor=step", "callbacks.model_checkpoint.mode=min",
                            f"callbacks.model_checkpoint.dirpath={ck}"))
    assert sorted(p.name for p in ck.iterdir()) == ["epoch_000.ckpt", "last.ckpt"]
    assert torch.load(ck / "last.ckpt", weights_only=True)["epoch"] == 1
    assert torch.load(ck / "epoch_000.ckpt", weights_only=True)["epoch"] == 0


def test_the_test_after_training_uses_the_checkpoint_test_ckpt_names(make_cfg, tmp_path, monkeypatch):
    # As above, the best checkpoint is epoch 0 and last.ckpt epoch 1. A spy on Trainer.test records what it
    # gets (a few steps of the tiny model score 0 everywhere, so the results cannot tell the weights apart).
    import lightning as L

    seen, real_test = {}, L.Trainer.test

    def spy(self, model, *args, ckpt_path=None, **kwargs):
        seen.update(ckpt_path=ckpt_path, weights={k: v.clone() for k, v in model.state_dict().items()})
        return real_test(self, model, *args, ckpt_path=ckpt_path, **kwargs)

    monkeypatch.setattr(L.Trainer, "test", spy)

    def run(tag, *extra):
        ck = tmp_path / tag
        train(make_cfg(*SHORT[:-1], "callbacks.model_checkpoint.monitor=step", "callbacks.model_checkpoint.mode=min",
                       f"callbacks.model_checkpoint.dirpath={ck}", *extra))
        return ck

    ck = run("best")
    assert Path(seen["ckpt_path"]) == ck / "epoch_000.ckpt"
    ck = run("last", "test_ckpt=last")
    final = torch.load(ck / "last.ckpt", weights_only=True)["state_dict"]
    assert seen["ckpt_path"] is None and all(torch.equal(seen["weights"][k], final[k]) for k in final)
    with pytest.raises(ValueError, match="test_ckpt"):
        run("bad", "test_ckpt=final")
    assert not (tmp_path / "bad").exists()  # refused before training, not after it


def test_rng_states_come_back_when_a_fit_loads_the_checkpoint_only():
    import random
    from types import SimpleNamespace

    import numpy as np
    from lightning.pytorch.trainer.states import TrainerFn

    from fsnet.callbacks.rng_state import RngStateCheckpoint, restore_rng_states

    def trainer(fn):
        return SimpleNamespace(state=SimpleNamespace(fn=fn))

    callback, checkpoint = RngStateCheckpoint(), {}
    torch.manual_seed(0), np.random.seed(0), random.seed(0)
    callback.on_save_checkpoint(trainer(TrainerFn.FITTING), None, checkpoint)
    expected = (torch.rand(3), np.random.rand(3), random.random())
    callback.on_load_checkpoint(trainer(TrainerFn.TESTING), None, checkpoint)
    assert not torch.equal(torch.rand(3), expected[0])
    callback.on_load_checkpoint(trainer(TrainerFn.FITTING), None, checkpoint)
    assert torch.equal(torch.rand(3), expected[0]) and np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]
    with pytest.raises(ValueError, match=r"missing \['numpy', 'python'\]"):
        restore_rng_states({"torch": torch.get_rng_state()})


def test_installed_commands_find_their_configs_from_any_directory(tmp_path: Path):
    bin_dir = Path(sys.executable).parent
    for command in ("fsnet-train", "fsnet-synth"):
        proc = subprocess.run([str(bin_dir / command), "--cfg", "job"], cwd=tmp_path, capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert "paths:" in proc.stdout


def test_train_generates_missing_synthetic_data_and_says_so(tmp_path: Path):
    bin_dir = Path(sys.executable).parent
    root = tmp_path / "generated"
    # The fewest frames that still give a training batch (2 train frames hold >= 2 objects) and a test frame.
    items = ("train_frames=2", "test_frames=1", "frames_per_scene=1", "camera.width=160", "camera.height=120",
             "workers=1", "models.train_per_category=1", "models.test_per_category=1")
    synth = "data.generate.overrides=[" + ",".join(f"'{item}'" for item in items) + "]"
    # kernel_backend=torch: a fresh process would otherwise build the native kernel (a minute) if this checkout's
    # build is not cached yet; the kernels are tested in tests/ops.
    proc = subprocess.run([str(bin_dir / "fsnet-train"), f"data.root={root}", synth, "model=fsnet_tiny",
                           "model.net.kernel_backend=torch", "debug=fdr", "data.num_workers=0", "data.batch_size=2",
                           "data.train_points.n_points=128", "data.train_points.min_object_points=5",
                           "data.val_frames=1",
                           f"paths.log_dir={tmp_path / 'logs'}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{root}: generating the synthetic default" in proc.stderr
    assert (root / "dataset_card.json").exists() and (root / "Real" / "train_list.txt").exists()
    assert "IoU mode exact" in proc.stdout


def test_validation_pictures_reach_tensorboard(tiny_root, tmp_path):
    from tiny_runs import tiny_overrides, train_and_read_tensorboard

    kept = {"~logger.tensorboard", "~callbacks.pose_images"}
    overrides = [o for o in tiny_overrides(tiny_root, tmp_path) if o not in kept]
    tags = train_and_read_tensorboard(
        [*overrides, "+experiment=med5", "trainer.max_epochs=1", "trainer.limit_train_batches=2",
         "trainer.num_sanity_val_steps=0", "test=false"],
        tmp_path,
    )  # fmt: skip
    assert "val/boxes" in tags["images"]


def test_testing_needs_a_checkpoint_and_a_bad_one_stops_before_anything_is_built(make_cfg, tmp_path, monkeypatch):
    from fsnet.inference.checkpoint import CheckpointError

    built = []
    monkeypatch.setattr("fsnet.cli.train.ensure_data", lambda cfg: built.append("data"))
    with pytest.raises(ValueError, match="train=false tests a trained model: give its checkpoint with ckpt_path"):
        train(make_cfg("train=false"))
    broken = tmp_path / "broken.ckpt"
    broken.write_bytes(b"PK\x03\x04" + bytes(100))
    for extra in (("train=false",), ()):  # testing it, or resuming from it
        with pytest.raises(CheckpointError, match="broken.ckpt: not a readable checkpoint"):
            train(make_cfg(*extra, f"ckpt_path={broken}"))
    assert not built and not (tmp_path / "run").exists()


@pytest.mark.parametrize("content", [b"\x00 truncated", b"PK\x03\x04 not really a zip"])
def test_a_corrupted_checkpoint_ends_fsnet_train_in_one_line_naming_it(tiny_root, tmp_path, content):
    bad = tmp_path / "corrupted.ckpt"
    bad.write_bytes(content)
    proc = subprocess.run([str(Path(sys.executable).parent / "fsnet-train"), f"data.root={tiny_root}", "train=false",
                           f"ckpt_path={bad}", f"paths.log_dir={tmp_path / 'logs'}"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"fsnet-train: error: {bad}: not a readable checkpoint")
    assert "Traceback" not in proc.stderr and "weights_only=False" not in proc.stderr


def test_a_missing_dataset_ends_fsnet_train_in_one_line_naming_the_path(tmp_path):
    typo = tmp_path / "NOCS_typo"
    proc = subprocess.run([str(Path(sys.executable).parent / "fsnet-train"), "data=nocs", f"data.root={typo}",
                           f"paths.log_dir={tmp_path / 'logs'}"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith(f"fsnet-train: error: data.root={typo}: no dataset there")
    assert not typo.exists()
