"""SIGTERM / SIGINT during fsnet-train: last.ckpt written at the next step, the fit stopped, no test, and the
checkpoint resumes (``fsnet.callbacks.SignalStop``)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import pytest
import torch

from fsnet.callbacks.signal_stop import SignalStop, StoppedBySignal
from fsnet.cli.train import train
from tiny_runs import tiny_overrides

SHORT = ("+experiment=med5", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1",
         "trainer.num_sanity_val_steps=0")


class RaiseSignalAt(L.Callback):
    """Sends ``signal_name`` to this process at the end of training step ``step`` (1-based)."""

    def __init__(self, signal_name: str, step: int) -> None:
        self.signum, self.step = signal.Signals[signal_name], step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            signal.raise_signal(self.signum)


def test_sigint_mid_epoch_writes_last_ckpt_at_that_step_skips_the_test_and_resumes(make_cfg, tmp_path, monkeypatch):
    tested = []
    monkeypatch.setattr(L.Trainer, "test", lambda *args, **kwargs: tested.append(1))
    ck = tmp_path / "ck"
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    # 2 steps an epoch. The signal comes after SignalStop's hook of step 3 (the first of epoch 1) has run, so the
    # stop is at step 4: mid-epoch, after epoch 0's last.ckpt.
    cfg = make_cfg(*SHORT, "trainer.max_epochs=4", f"callbacks.model_checkpoint.dirpath={ck}",
                   "+callbacks.raise_signal._target_=test_signals.RaiseSignalAt",
                   "+callbacks.raise_signal.signal_name=SIGINT", "+callbacks.raise_signal.step=3")
    with pytest.raises(StoppedBySignal) as stopped:
        train(cfg)
    stop = stopped.value
    assert (stop.signal_name, stop.exit_status, stop.checkpoint) == ("SIGINT", 130, ck / "last.ckpt")
    assert f"ckpt_path={ck / 'last.ckpt'}" in str(stop)
    assert not tested  # no test after a signal
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # handlers restored
    checkpoint = torch.load(ck / "last.ckpt", weights_only=True)
    assert (checkpoint["epoch"], checkpoint["global_step"]) == (1, 4)
    assert "rng_states" in checkpoint and checkpoint["optimizer_states"]
    # Resuming continues from step 4 to the end of the 3 epochs (6 steps) and then tests.
    resumed = make_cfg(*SHORT, "trainer.max_epochs=3", f"callbacks.model_checkpoint.dirpath={tmp_path / 'ck2'}",
                       f"ckpt_path={ck / 'last.ckpt'}")
    train(resumed)
    assert tested
    assert torch.load(tmp_path / "ck2" / "last.ckpt", weights_only=True)["global_step"] == 6


def fake_trainer(tmp_path: Path, filename: str = "last") -> SimpleNamespace:
    from lightning.pytorch.callbacks import ModelCheckpoint

    saved = []
    return SimpleNamespace(checkpoint_callbacks=[ModelCheckpoint(dirpath=tmp_path, filename=filename)], world_size=1,
                           current_epoch=2, global_step=17, save_checkpoint=saved.append, saved=saved)


def test_a_signal_only_sets_a_flag_the_next_step_saves_and_raises_a_second_one_goes_to_the_old_handler(tmp_path):
    calls = []
    old = signal.signal(signal.SIGTERM, lambda signum, frame: calls.append(signum))
    try:
        callback, trainer = SignalStop(), fake_trainer(tmp_path)
        callback.on_train_start(trainer, None)
        callback.on_train_batch_end(trainer, None, None, None, 0)  # no signal: nothing happens
        assert trainer.saved == []
        signal.raise_signal(signal.SIGTERM)
        assert callback.received == signal.SIGTERM and calls == [] and trainer.saved == []
        with pytest.raises(StoppedBySignal, match=r"SIGTERM in epoch 2 after 17 optimiser steps"):
            callback.on_train_batch_end(trainer, None, None, None, 0)
        assert trainer.saved == [tmp_path / "last.ckpt"]
        signal.raise_signal(signal.SIGTERM)  # while stopping: the previous handler, and it stays
        assert calls == [signal.SIGTERM]
        signal.raise_signal(signal.SIGTERM)
        assert calls == [signal.SIGTERM] * 2
    finally:
        signal.signal(signal.SIGTERM, old)


def test_a_missing_last_checkpoint_is_refused_before_training(tmp_path):
    with pytest.raises(ValueError, match=r"no ModelCheckpoint with filename 'last'.*\['epoch_\{epoch\}'\]"):
        SignalStop().on_train_start(fake_trainer(tmp_path, filename="epoch_{epoch}"), None)
    with pytest.raises(ValueError, match="signal names"):
        SignalStop(signals=["SIGNOPE"])


@pytest.mark.slow
def test_sigterm_to_fsnet_train_stops_promptly_with_a_checkpoint_and_the_run_resumes(tiny_root, tmp_path):
    command = str(Path(sys.executable).parent / "fsnet-train")
    ck = tmp_path / "ck"
    args = [*tiny_overrides(tiny_root, tmp_path / "logs", *SHORT), f"callbacks.model_checkpoint.dirpath={ck}"]
    proc = subprocess.Popen([command, *args, "trainer.max_epochs=1000"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not (ck / "last.ckpt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()[1][-3000:]
    time.sleep(1.0)  # into the next epoch
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert time.monotonic() - sent < 30, "the run took long to stop"
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    match = re.search(r"fsnet-train: stopped on SIGTERM in epoch (\d+) after (\d+) optimiser steps; wrote (\S+); "
                      r"resume with ckpt_path=(\S+)", err)
    assert match and Path(match[3]) == Path(match[4]) == ck / "last.ckpt", err[-3000:]
    assert "IoU mode" not in out  # the test did not run
    checkpoint = torch.load(ck / "last.ckpt", weights_only=True)
    epoch, step = checkpoint["epoch"], checkpoint["global_step"]
    assert (epoch, step) == (int(match[1]), int(match[2])) and step >= 3
    # Resume for one more epoch than the stopped one: it finishes (and tests).
    done = subprocess.run([command, *args, f"ckpt_path={ck / 'last.ckpt'}", f"trainer.max_epochs={epoch + 2}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "IoU mode exact" in done.stdout
    final = torch.load(ck / "last.ckpt", weights_only=True)
    assert final["global_step"] == 3 * (epoch + 2) > step


def test_sigterm_while_fsnet_train_generates_its_data_leaves_it_resumable(tmp_path):
    import json

    root = tmp_path / "generated"
    items = ("train_frames=400", "test_frames=10", "frames_per_scene=10", "camera.width=160", "camera.height=120",
             "workers=1", "models.train_per_category=1", "models.test_per_category=1")
    synth = "data.generate.overrides=[" + ",".join(f"'{item}'" for item in items) + "]"
    command = str(Path(sys.executable).parent / "fsnet-train")
    proc = subprocess.Popen([command, f"data.root={root}", synth, "model=fsnet_tiny", f"paths.log_dir={tmp_path}"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(root.glob("Real/train/*/*_label.pkl")) and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert f"while generating data.root={root}" in err and "run the same command again" in err
    assert "Traceback" not in err
    assert json.loads((root / "dataset_card.json").read_text())["complete"] is False  # ensure_data resumes it
