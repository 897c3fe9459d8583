"""Restricted loading of the pickles NOCS-family data and result files come in.

A pickle can run arbitrary code when loaded; these files come from other people's downloads, so only
numpy arrays, numpy scalars and builtin containers are accepted and anything else is refused.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

_ALLOWED: dict[str, frozenset[str]] = {
    "builtins": frozenset({"dict", "list", "tuple", "set", "frozenset", "int", "float", "complex",
                           "str", "bytes", "bytearray", "bool", "slice", "range"}),
    "collections": frozenset({"OrderedDict", "defaultdict"}),
    "numpy": frozenset({"ndarray", "dtype", "float64", "float32", "int64", "int32", "uint8", "bool_"}),
    "numpy.core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy._core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy.core.numeric": frozenset({"_frombuffer"}),
    "numpy._core.numeric": frozenset({"_frombuffer"}),
    "_codecs": frozenset({"encode"}),
}


class UnsafePickleError(pickle.UnpicklingError):
    """Raised when a pickle asks for anything but numpy arrays and builtin containers."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if name in _ALLOWED.get(module, ()):
            return super().find_class(module, name)
        raise UnsafePickleError(f"refusing to load {module}.{name}: only numpy arrays and builtin containers "
                                "are accepted")


def safe_loads(data: bytes) -> Any:
    """Unpickle ``data`` accepting only numpy arrays, numpy scalars and builtin containers.

    Python 2 pickles (as the original NOCS files are) are read with ``encoding='latin1'``.
    """
    return _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()


def safe_load(path: str | Path) -> Any:
    """Load a pickle file with :func:`safe_loads`; errors name the file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise OSError(f"{path}: cannot read file ({err.strerror or err})") from err
    try:
        return safe_loads(data)
    except UnsafePickleError as err:
        raise UnsafePickleError(f"{path}: {err}") from None
    except Exception as err:  # truncated or not a pickle at all
        raise pickle.UnpicklingError(f"{path}: not a readable pickle ({type(err).__name__}: {err})") from None
