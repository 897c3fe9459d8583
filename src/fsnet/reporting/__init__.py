"""Experiment results: what every run writes (``metrics.json``) and how ``fsnet-report`` collects runs into
the paper's tables and figures."""

from fsnet.reporting.ablation import ABLATION_ROWS, SWITCHES, ablation_switches
from fsnet.reporting.collect import RunResult, collect_runs
from fsnet.reporting.run_metrics import run_document, write_run_metrics
