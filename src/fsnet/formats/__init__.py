"""File formats, below everything that reads or writes them (synth, data, models, metrics users, cli).

- :mod:`.images`: PNG files and the generic colour / depth / mask codecs;
- :mod:`.dataset_card`: ``dataset_card.json``, the generator's description of a dataset folder (any layout);
- :mod:`.nocs`: the NOCS dataset layout (reader, checker, writer);
- :mod:`.detections`: the 2D detections JSON, the hand-over from the detector to the pose network;
- :mod:`.nocs_results`: the per-image NOCS result files ``fsnet-score`` reads.

Formats depend only on :mod:`fsnet.constants`, :mod:`fsnet.geometry` and :mod:`fsnet.utils`.
"""
