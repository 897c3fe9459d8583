"""Tests of the synthetic dataset run (fsnet.synth.generate): determinism across workers, refusal / overwrite /
resume after an interruption, the layout checker, geometric consistency of depth, NOCS map and labels in the
written files, the ``fsnet-synth`` command."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from synth_tiny import tiny

from fsnet.cli.data import run_check
from fsnet.constants import MEAN_SIZES_M, category_name
from fsnet.formats.nocs import SUFFIXES, IncompleteDatasetError, NocsLayout, check_frame
from fsnet.synth.config import CameraConfig, SynthConfig
from fsnet.synth.generate import frame_tasks, generate_dataset
from fsnet.synth.refusal import DatasetExistsError
from fsnet.synth.render import Camera
from fsnet.synth.sensor import noise_sigma_mm


def tree(root: Path) -> dict[str, bytes]:
    """Every file under root (relative POSIX path -> bytes)."""
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}



@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, SynthConfig, dict[str, bytes]]:
    root = tmp_path_factory.mktemp("synth") / "ref"
    cfg = tiny(root)
    assert generate_dataset(cfg) == root
    return root, cfg, tree(root)



def test_layout_passes_the_checker_and_card_counts_match(reference):
    root, cfg, files = reference
    out = io.StringIO()
    assert run_check(root, progress=False, out=out) == 0, out.getvalue()
    assert "no problems" in out.getvalue()
    for split in ("train", "test"):  # label poses agree with depth and NOCS map under the sensor noise
        assert f"  {split}: label poses compared with the depth on 4 frames" in out.getvalue()
    layout = NocsLayout(root)
    card = layout.dataset_card()
    assert card["generator"] == "fsnet-synth" and card["complete"] and card["seed"] == cfg.seed
    assert card["config"] == cfg.identity()
    assert "root" not in card["config"] and "workers" not in card["config"]
    for split in ("train", "test"):
        frames = layout.split_frames(split)
        assert [f.name for f in frames] == [f"{split}/scene_{s}/{i:04d}" for s in (1, 2) for i in (0, 1)]
        model_files = {p.stem for p in (root / "obj_models" / f"real_{split}").glob("*.obj")}
        counts = dict.fromkeys(cfg.categories, 0)
        for frame in frames:
            assert check_frame(frame).problems == []
            label = frame.load_label()
            assert set(label["model_list"]) <= model_files  # train scenes use train models, test test ones
            for cid in label["class_ids"]:
                counts[category_name(cid)] += 1
        assert card["counts"][split]["instances"] == counts
        assert card["counts"][split]["frames"] == 4 and card["counts"][split]["scenes"] == 2
        assert card["counts"][split]["models"] == dict.fromkeys(cfg.categories, 1)
    assert not any(name.endswith(".tmp") or "/." in name for name in files)



def test_workers_give_byte_identical_files(reference, tmp_path):
    root, cfg, files = reference
    generate_dataset(dataclasses.replace(cfg, root=str(tmp_path / "w2"), workers=2))
    other = tree(tmp_path / "w2")
    assert sorted(other) == sorted(files)
    assert [k for k in files if files[k] != other[k]] == []



def test_refuses_existing_output_then_overwrites(reference, tmp_path):
    root, cfg, files = reference
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    stale = copy / "Real" / "train" / "scene_9" / "0000_meta.txt"
    stale.parent.mkdir()
    stale.write_text("1 1 stale\n")
    with pytest.raises(DatasetExistsError, match="overwrite=true"):
        generate_dataset(dataclasses.replace(cfg, root=str(copy)))
    assert stale.exists()
    generate_dataset(dataclasses.replace(cfg, root=str(copy), overwrite=True))
    assert tree(copy) == files  # the stale frame is gone, the rest is regenerated identically



def test_overwrite_never_deletes_foreign_data(reference, tmp_path):
    _, cfg, _ = reference
    foreign = tmp_path / "nocs"
    (foreign / "Real" / "train").mkdir(parents=True)
    (foreign / "Real" / "train_list.txt").write_text("train/scene_1/0000\n")
    for flag in ("overwrite", "resume"):
        with pytest.raises(DatasetExistsError, match="fsnet-synth"):
            generate_dataset(dataclasses.replace(cfg, root=str(foreign), **{flag: True}))
    assert (foreign / "Real" / "train_list.txt").read_text() == "train/scene_1/0000\n"



def test_interrupted_run_leaves_no_complete_looking_frame_and_resumes(reference, tmp_path, monkeypatch):
    root, cfg, files = reference
    out = tmp_path / "run"
    real_replace = os.replace
    cut = "test/scene_1/0001_mask.png"

    def replace(src, dst, *args, **kwargs):
        if Path(dst).as_posix().endswith(cut):
            raise KeyboardInterrupt  # the user presses Ctrl-C while frame 6 of 8 is being written
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(dataclasses.replace(cfg, root=str(out)))
    monkeypatch.setattr(os, "replace", real_replace)

    with pytest.raises(IncompleteDatasetError, match="resume=true"):
        NocsLayout(out)  # readers refuse the partial folder
    layout = NocsLayout(out, allow_incomplete=True)
    assert layout.dataset_card()["complete"] is False
    assert not (out / "Real" / "train_list.txt").exists()
    complete = [f"{split}/scene_{s}/{i:04d}" for split, s, i in frame_tasks(cfg)][:5]
    labels = sorted(p.relative_to(out / "Real").as_posix()[: -len("_label.pkl")]
                    for p in (out / "Real").rglob("*_label.pkl"))
    assert labels == sorted(complete)
    for name in complete:  # every frame that looks complete is complete and final
        frame = layout.frame(name)
        assert check_frame(frame).problems == []
        for kind in SUFFIXES:
            rel = f"Real/{name}{SUFFIXES[kind]}"
            assert (out / rel).read_bytes() == files[rel]
    cut_frame = layout.frame("test/scene_1/0001")
    assert cut_frame.color_path.exists() and not cut_frame.is_complete()
    assert check_frame(cut_frame).problems  # the checker reports the incomplete frame
    # A hard kill can also leave the writer's temporary files behind.
    (out / "Real" / "test" / "scene_1" / ".0001_mask.png.4242.deadbeef.tmp").write_bytes(b"partial")

    with pytest.raises(DatasetExistsError, match="resume=true"):
        generate_dataset(dataclasses.replace(cfg, root=str(out)))
    with pytest.raises(DatasetExistsError, match="seed"):
        generate_dataset(dataclasses.replace(cfg, root=str(out), resume=True, seed=1))
    before = (out / "Real" / "train" / "scene_1" / "0000_color.png").stat().st_mtime_ns
    generate_dataset(dataclasses.replace(cfg, root=str(out), resume=True))
    assert tree(out) == files
    assert (out / "Real" / "train" / "scene_1" / "0000_color.png").stat().st_mtime_ns == before  # kept



def test_split_without_models_is_refused():
    with pytest.raises(ValueError, match="no test models"):
        generate_dataset(tiny("unused", models={"train_per_category": 1, "test_per_category": 0}))



def _back_projection_errors(frame, camera: Camera):
    """Per annotated instance: model coordinates from depth + label pose, decoded NOCS map, rays, z, scale and
    mask pixel count."""
    label, depth, mask, coord = frame.load_label(), frame.load_depth(), frame.load_mask(), frame.load_coord()
    out = []
    for k, iid in enumerate(label["instance_ids"]):
        rows, cols = np.nonzero((mask == iid) & (depth > 0))
        z = depth[rows, cols].astype(np.float64) / 1000.0
        rays = np.stack([(cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy, np.ones_like(z)], 1)
        X = rays * z[:, None]
        R = label["rotations"][k].astype(np.float64)
        t, s = label["translations"][k].astype(np.float64), float(label["scales"][k])
        p = (X - t) @ R / s
        out.append((p, coord[rows, cols].astype(np.float64), rays, z, s, int((mask == iid).sum())))
    return out



def test_depth_nocs_map_and_pose_agree_exactly_without_noise(tmp_path):
    cfg = tiny(tmp_path / "clean", train_frames=0, test_frames=3, frames_per_scene=3, effects=False,
               camera={"width": 320, "height": 240})
    generate_dataset(cfg)
    camera = cfg.camera.camera()
    checked = 0
    for frame in NocsLayout(tmp_path / "clean").split_frames("test"):
        for p, c, rays, z, s, n_mask in _back_projection_errors(frame, camera):
            assert len(z) == n_mask  # no sensor effects: every object pixel has a depth
            # Coordinates are stored as round(255 (p + 0.5)); depth as whole millimetres (<= 0.5 mm along
            # the ray); plus float32 slack.
            bound = 0.5 / 255 + 0.5e-3 * np.linalg.norm(rays, axis=1) / s + 1e-5
            assert np.all(np.abs(p - c) <= bound[:, None]), np.abs(p - c).max()
            checked += len(z)
    assert checked > 1000



def test_depth_nocs_map_and_pose_agree_within_sensor_noise(reference):
    root, cfg, _ = reference
    camera = cfg.camera.camera()
    for frame in NocsLayout(root).split_frames("train"):
        label = frame.load_label()
        for (p, c, rays, z, s, n_mask), cid in zip(_back_projection_errors(frame, camera), label["class_ids"],
                                                    strict=True):
            assert len(z) < n_mask or n_mask < 60  # dropout removed some object pixels
            err_m = np.linalg.norm(p - c, axis=1) * s  # metres
            sigma_m = noise_sigma_mm(z, cfg.sensor) * 1e-3 * np.linalg.norm(rays, axis=1)
            quant_m = np.sqrt(3) * 0.5 / 255 * s + 0.5e-3 * np.linalg.norm(rays, axis=1)
            assert np.mean(err_m <= 5 * sigma_m + quant_m) > 0.999
            assert np.median(err_m) <= np.median(sigma_m + quant_m)
            diag = np.linalg.norm(MEAN_SIZES_M[category_name(cid)])
            assert 1 - cfg.scene.scale_jitter - 1e-6 <= s / diag <= 1 + cfg.scene.scale_jitter + 1e-6



def _cli(args: list[str], cwd: Path, env_data: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("fsnet-synth")
    env = {**os.environ, "FSNET_DATA": str(env_data)}
    return subprocess.run([str(exe), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)



def test_cli_runs_from_any_directory_and_refuses_a_second_run(tmp_path):
    args = ["train_frames=2", "test_frames=2", "frames_per_scene=2", "camera.width=160", "camera.height=120",
            "models.train_per_category=1", "models.test_per_category=1", "workers=1", "min_visible_px=20"]
    first = _cli(args, tmp_path, tmp_path / "data")
    assert first.returncode == 0, first.stderr
    root = tmp_path / "data" / "synthetic"  # ${paths.data_dir}/synthetic with FSNET_DATA
    assert "wrote" in first.stdout and run_check(root, progress=False, out=io.StringIO()) == 0
    assert sorted(p.name for p in root.iterdir()) == ["Real", "dataset_card.json", "obj_models"]
    assert list((tmp_path / "logs" / "synth" / "runs").iterdir())  # Hydra's run folder, not in the data
    second = _cli(args, tmp_path, tmp_path / "data")
    assert second.returncode == 1 and "overwrite=true" in second.stderr
    card = json.loads((root / "dataset_card.json").read_text())
    assert card["counts"]["train"]["frames"] == 2



@pytest.mark.slow
def test_killed_process_resumes_to_identical_files(reference, tmp_path):
    """SIGKILL a real run mid-way (no cleanup at all), then resume: same bytes as an uninterrupted run."""
    _, cfg, _ = reference
    cfg = dataclasses.replace(cfg, root=str(tmp_path / "ref"), train_frames=20, test_frames=6,
                              camera=CameraConfig(width=320, height=240))
    generate_dataset(cfg)
    files = tree(tmp_path / "ref")
    out = tmp_path / "killed"
    code = ("import sys; from fsnet.synth.config import SynthConfig; "
            "from fsnet.synth.generate import generate_dataset; "
            "generate_dataset(SynthConfig.from_mapping(json.loads(sys.argv[1])))")
    spec = {**cfg.identity(), "root": str(out), "workers": 1, "progress": False}
    proc = subprocess.Popen([sys.executable, "-c", "import json; " + code, json.dumps(spec)])
    deadline = time.time() + 60
    while time.time() < deadline and len(list(out.rglob("*_label.pkl"))) < 6:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "Real" / "test_list.txt").exists()  # killed before the end
    for path in out.rglob("*_label.pkl"):
        name = path.relative_to(out / "Real").as_posix()[: -len("_label.pkl")]
        assert check_frame(NocsLayout(out, allow_incomplete=True).frame(name)).problems == []
    generate_dataset(dataclasses.replace(cfg, root=str(out), resume=True))
    assert tree(out) == files
