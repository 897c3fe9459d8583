"""retain_freed_memory: repeated large allocations stop page-faulting (checked in a fresh process)."""

from __future__ import annotations

import subprocess
import sys

import pytest

SCRIPT = """
import resource, torch
from fsnet.utils.allocator import retain_freed_memory

def faults():
    for _ in range(2):  # warm up
        torch.ones(16 << 20)  # 64 MB: above glibc's largest dynamic mmap threshold (32 MiB)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        torch.ones(16 << 20)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

plain = faults()
applied = retain_freed_memory()
faults()  # the heap settles within a few cycles
print(applied, plain, faults())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc only")
def test_retained_memory_stops_page_faults_of_repeated_large_tensors():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
    applied, plain, retained = out.split()
    assert applied == "True"
    assert int(plain) > 5 * 10000  # every 64 MB tensor faults its ~16k pages in afresh
    assert int(retained) < int(plain) // 5
