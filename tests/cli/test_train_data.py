"""fsnet-train's dataset rule: generate only the synthetic default, only into an absent or empty folder, or to
complete an interrupted generation; anything else missing is an error naming data.root."""

from __future__ import annotations

import json

import pytest

from fsnet.cli import train as train_cli
from fsnet.utils.config import compose_config


@pytest.fixture
def generated(monkeypatch):
    """Record generate_dataset calls instead of generating."""
    calls = []
    monkeypatch.setattr("fsnet.synth.generate.generate_dataset", lambda cfg: calls.append(cfg))
    return calls


def test_a_missing_real_dataset_is_an_error_naming_the_root(tmp_path, generated):
    cfg = compose_config("train", ["data=nocs", f"data.root={tmp_path / 'typo'}"])
    with pytest.raises(FileNotFoundError, match=r"data.root=.*typo: no dataset there"):
        train_cli.ensure_data(cfg)
    assert not generated and not (tmp_path / "typo").exists()


def test_the_synthetic_default_is_generated_into_an_absent_folder_only(tmp_path, generated, capsys):
    root = tmp_path / "syn"
    cfg = compose_config("train", [f"data.root={root}", "data.generate.overrides=['train_frames=3']"])
    train_cli.ensure_data(cfg)
    (call,) = generated
    assert call.root == str(root) and call.train_frames == 3 and call.resume is False
    assert call.models.train_per_category == 4  # the demo preset
    assert f"{root}: generating the synthetic default" in capsys.readouterr().err
    root.mkdir()
    (root / "notes.txt").write_text("someone's files")
    with pytest.raises(FileExistsError, match="not empty but holds no dataset"):
        train_cli.ensure_data(cfg)
    assert len(generated) == 1


def test_an_interrupted_generation_is_completed_and_a_complete_one_left_alone(tmp_path, generated, capsys):
    root = tmp_path / "syn"
    (root / "Real").mkdir(parents=True)
    (root / "dataset_card.json").write_text(json.dumps({"complete": False}))
    cfg = compose_config("train", [f"data.root={root}"])
    train_cli.ensure_data(cfg)
    assert generated[-1].resume is True
    assert "completing the interrupted generation" in capsys.readouterr().err
    (root / "dataset_card.json").write_text(json.dumps({"complete": True}))
    train_cli.ensure_data(cfg)
    assert len(generated) == 1
    real = compose_config("train", ["data=nocs", f"data.root={root}"])
    (root / "dataset_card.json").write_text(json.dumps({"complete": False}))
    train_cli.ensure_data(real)  # a real data config never generates; its reader refuses the folder
    assert len(generated) == 1


def test_the_datamodule_gets_no_generation_settings():
    cfg = compose_config("train", [])
    assert "generate" in cfg.data and "generate" not in train_cli.datamodule_config(cfg)


def test_generator_refusals_are_worded_for_fsnet_train(tmp_path, monkeypatch):
    from fsnet.synth.refusal import DatasetExistsError, Fix

    def refuse(cfg):
        raise DatasetExistsError(tmp_path, "holds an interrupted run of another config", (Fix.SAME_CONFIG,
                                                                                         Fix.OVERWRITE))

    monkeypatch.setattr("fsnet.synth.generate.generate_dataset", refuse)
    cfg = compose_config("train", [f"data.root={tmp_path / 'absent'}"])
    with pytest.raises(FileExistsError) as info:
        train_cli.ensure_data(cfg)
    message = str(info.value)
    assert "data.generate settings" in message and "delete the folder" in message
    assert "overwrite=true" not in message and "resume=true" not in message
