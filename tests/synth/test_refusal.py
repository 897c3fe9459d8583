"""Refusals of the output folder (fsnet.synth.refusal) name the options of the command the user ran."""

from __future__ import annotations

import pickle

import pytest
from synth_tiny import tiny

from fsnet.formats.dataset_card import write_dataset_card
from fsnet.synth.generate import GENERATOR, generate_dataset
from fsnet.synth.refusal import DatasetExistsError, Fix


def _refusal(root, **changes) -> DatasetExistsError:
    with pytest.raises(DatasetExistsError) as info:
        generate_dataset(tiny(root, **changes))
    return info.value


def test_a_folder_of_an_interrupted_run_is_worded_for_synth_and_for_train(tmp_path):
    root = tmp_path / "data"
    write_dataset_card(root, {"generator": GENERATOR, "complete": False})  # killed before the first frame
    err = _refusal(root)
    assert err.fixes == (Fix.OVERWRITE, Fix.RESUME, Fix.OTHER_ROOT) and err.root == root
    assert str(err) == (f"{root} already exists and is not empty (dataset_card.json). Pass overwrite=true to "
                        "regenerate it, resume=true to complete an interrupted run with the same config, or "
                        "choose another root=")
    train = err.worded("fsnet-train")
    assert train.startswith(f"{root} already exists and is not empty (dataset_card.json). Delete the folder, ")
    assert f"`fsnet-synth root={root} resume=true`" in train and train.endswith("or point data.root elsewhere")
    assert "overwrite" not in train and " root=" not in train.replace(f"fsnet-synth root={root}", "")


def test_a_foreign_folder_suggests_no_resume_and_train_names_data_root(tmp_path):
    root = tmp_path / "mine"
    root.mkdir()
    (root / "notes.txt").write_text("not a dataset")
    err = _refusal(root)
    assert "resume" not in str(err) and "overwrite=true" in str(err)  # resume would refuse a foreign folder
    assert err.worded("fsnet-train").endswith("Delete the folder or point data.root elsewhere")
    not_a_folder = _refusal(root / "notes.txt")
    assert str(not_a_folder).endswith("exists and is not a folder. Choose another root=")
    assert not_a_folder.worded("fsnet-train").endswith("exists and is not a folder. Point data.root elsewhere")
    assert (root / "notes.txt").read_text() == "not a dataset"


def test_resuming_with_another_config_is_worded_for_each_command(tmp_path):
    root = tmp_path / "data"
    write_dataset_card(root, {"generator": GENERATOR, "complete": False, "config": {"seed": 1}})
    err = _refusal(root, resume=True)
    assert "would mix two datasets" in str(err)
    assert str(err).endswith("Use the same config to resume or pass overwrite=true to regenerate it")
    assert err.worded("fsnet-train").endswith(
        "Use the data.generate settings the folder was generated with or delete the folder")


def test_the_error_survives_pickling_and_refuses_unknown_commands(tmp_path):
    err = DatasetExistsError(tmp_path, "in the way", [Fix.REMOVE])
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) == "in the way. Remove it yourself" and again.fixes == (Fix.REMOVE,)
    with pytest.raises(ValueError, match="command must be one of"):
        err.worded("fsnet-score")
