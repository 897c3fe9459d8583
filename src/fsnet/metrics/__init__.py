"""NOCS-convention pose metrics (torchmetrics) and the plain reference transcription they are checked against."""

from fsnet.metrics.nocs_map import HEADLINE_KEYS, NocsPoseMAP, format_table, headline

__all__ = ["HEADLINE_KEYS", "NocsPoseMAP", "format_table", "headline"]
