"""``fsnet-synth``: generate a synthetic dataset in the NOCS-REAL or BOP layout (Hydra app, ``conf/synth.yaml``).

Examples::

    fsnet-synth                                   # 1000 train / 250 test frames -> data/synthetic
    fsnet-synth +preset=demo root=/tmp/demo       # a few hundred frames
    fsnet-synth +preset=nocs_like workers=8       # NOCS-REAL sized
    fsnet-synth +preset=linemod_demo              # BOP layout, 13 LINEMOD-like objects
    fsnet-synth root=/tmp/demo overwrite=true     # regenerate
    fsnet-synth root=/tmp/demo resume=true        # complete an interrupted run

The dataset goes to ``root`` (default ``${paths.data_dir}/synthetic``; ``FSNET_DATA`` moves
``paths.data_dir``); Hydra's run folder goes under ``${paths.log_dir}``, never into the dataset.
"""

from __future__ import annotations

import json
import sys
import time

import hydra
from omegaconf import DictConfig

from fsnet.utils.config import CONFIG_DIR


@hydra.main(config_path=str(CONFIG_DIR), config_name="synth", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Generate the dataset the composed config describes; exits with status 1 when it refuses, and with
    ``128 + signal number`` (130 Ctrl-C, 143 SIGTERM) when stopped, leaving a dataset that ``resume=true``
    completes."""
    # Imported here so that `fsnet-synth --help` stays fast.
    from fsnet.formats.dataset_card import DATASET_CARD
    from fsnet.synth.generate import generate_dataset
    from fsnet.synth.refusal import DatasetExistsError
    from fsnet.synth.stop import GenerationStopped

    start = time.perf_counter()
    try:
        root = generate_dataset(cfg)
    except (DatasetExistsError, ValueError) as err:
        print(f"fsnet-synth: error: {err}", file=sys.stderr)
        sys.exit(1)
    except GenerationStopped as stop:  # Ctrl-C / SIGTERM: the workers are stopped, the card says incomplete
        print(f"fsnet-synth: {stop}", file=sys.stderr)
        sys.exit(stop.exit_status)
    seconds = time.perf_counter() - start
    card = json.loads((root / DATASET_CARD).read_text(encoding="utf-8"))
    counts = card.get("counts", {})
    frames = sum(int(c.get("frames", 0)) for c in counts.values())
    for split in ("train", "test"):
        c = counts.get(split, {})
        per = ", ".join(f"{k} {v}" for k, v in c.get("instances", {}).items())
        print(f"{split}: {c.get('frames', 0)} frames in {c.get('scenes', 0)} scenes; instances: {per}")
    print(f"wrote {root} ({frames} frames in {seconds:.1f} s, {frames / max(seconds, 1e-9):.2f} frames/s)")


if __name__ == "__main__":
    main()
