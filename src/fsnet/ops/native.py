"""Building and loading the compiled CPU kernels of the point-cloud ops (``csrc/``), on first use.

The extension holds the neighbour max of :func:`fsnet.ops.support_max`, :func:`fsnet.ops.knn`,
:func:`fsnet.ops.nearest_index`, :func:`fsnet.ops.gather_sum_` and :func:`fsnet.ops.randperm_prefix`; each op
calls it through :func:`native_kernel` when :func:`fsnet.ops.backend.use_native` says so (the last whenever it
builds).

The extension is built by :func:`torch.utils.cpp_extension.load` (a C++ compiler and ``ninja`` are needed)
into torch's extension cache (``TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``) once per
source version, CPU instruction set and checkout, which takes about a minute; later processes load it in well under
a second. :func:`native_kernel_error` says why it cannot be used, if it cannot.
"""

from __future__ import annotations

import functools
import hashlib
import os
import socket
import warnings
from pathlib import Path
from types import ModuleType

import torch

SOURCE_DIR = Path(__file__).with_name("csrc")
SOURCES = ("support_max.cpp", "knn.cpp", "gather_sum.cpp", "randperm_prefix.cpp", "bindings.cpp")
HEADERS = ("gcn3d_kernels.h", "simd.h")

_ARCH_FLAGS = {
    "AVX512": ["-mavx512f", "-mavx512bw", "-mavx512dq", "-mavx512vl", "-mfma", "-mavx2"],
    "AVX2": ["-mavx2", "-mfma"],
}
"""Instruction-set flags per torch CPU capability; the capability is part of the build's name, so one
extension cache shared by different machines (a network home directory) never serves the wrong code."""


BUILDER_FILE = "fsnet_builder"
"""File in the build folder naming the process (``host pid``) that started the build; torch's own ``lock`` file
says nothing about its owner."""


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def clear_stale_build_lock(build_dir: Path) -> bool:
    """Remove the ``lock`` of a build whose builder process on this host has died (a build interrupted by
    Ctrl-C or a kill leaves it, and every later process would wait for it forever). Returns whether it did.

    Args:
        build_dir: the extension's build folder in torch's extension cache.
    """
    lock, builder = build_dir / "lock", build_dir / BUILDER_FILE
    if not lock.exists() or not builder.exists():
        return False
    try:
        host, pid = builder.read_text().split()
        pid = int(pid)
    except ValueError:
        return False
    if host != socket.gethostname() or _process_alive(pid):
        return False
    warnings.warn(f"fsnet: removing the lock of an interrupted kernel build in {build_dir} (its process {pid} "
                  "is gone); building again", RuntimeWarning, stacklevel=3)
    lock.unlink(missing_ok=True)
    return True


def _claim_build(build_dir: Path) -> None:
    """Record this process as the builder when no build is running (see :data:`BUILDER_FILE`)."""
    clear_stale_build_lock(build_dir)
    if not (build_dir / "lock").exists():
        build_dir.mkdir(parents=True, exist_ok=True)
        (build_dir / BUILDER_FILE).write_text(f"{socket.gethostname()} {os.getpid()}")


def _cpu_capability() -> str:
    get = getattr(torch.backends.cpu, "get_cpu_capability", None)
    return get() if get is not None else "DEFAULT"


@functools.cache
def _load() -> tuple[ModuleType | None, str | None]:
    """(module, None) or (None, why it failed). Built at most once per process."""
    try:
        from torch.utils import cpp_extension

        cpp_extension.verify_ninja_availability()
        capability = _cpu_capability()
        flags = _ARCH_FLAGS.get(capability, [])
        text = b"".join((SOURCE_DIR / f).read_bytes() for f in (*SOURCES, *HEADERS))
        # The source folder is part of the name: torch rebuilds an extension whose recorded source paths
        # differ, so two checkouts sharing one cache would otherwise rebuild each other's build every run.
        digest = hashlib.sha1(text + " ".join(flags).encode() + str(SOURCE_DIR.resolve()).encode()).hexdigest()[:12]
        name = f"fsnet_gcn3d_{capability.lower()}_{digest}"
        _claim_build(Path(cpp_extension._get_build_directory(name, verbose=False)))
        module = cpp_extension.load(
            name=name,
            sources=[str(SOURCE_DIR / f) for f in SOURCES],
            extra_include_paths=[str(SOURCE_DIR)],
            extra_cflags=["-O3", "-fopenmp", *flags],
            extra_ldflags=["-fopenmp"],
            verbose=False,
        )
        return module, None
    except Exception as err:  # noqa: BLE001 - any build failure means "use the torch formulation"
        reason = f"{type(err).__name__}: {err}".strip()
        warnings.warn(
            f"fsnet: the native 3DGC kernel could not be built ({reason}); the torch formulation is used "
            "(same results, several times slower on CPU)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None, reason


def native_kernel_error() -> str | None:
    """None when the compiled kernel is usable, else the reason (compiler, ninja, build error)."""
    return _load()[1]


def native_kernel() -> ModuleType:
    """The compiled extension; RuntimeError naming the reason when it cannot be built."""
    module, error = _load()
    if module is None:
        raise RuntimeError(f"the native 3DGC kernels ({SOURCE_DIR}) could not be built: {error}")
    return module
