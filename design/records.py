"""JSON records: atomic writes and a stable number format."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_write_json", "clean_json", "read_json"]


def clean_json(value: Any, digits: int = 6) -> Any:
    """Plain JSON data with floats rounded to ``digits`` significant digits.

    numpy scalars and arrays become Python numbers and lists; non-finite
    floats become ``None`` (JSON has no NaN).
    """
    if isinstance(value, dict):
        return {str(k): clean_json(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean_json(v, digits) for v in value]
    if isinstance(value, np.ndarray):
        return clean_json(value.tolist(), digits)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if not math.isfinite(f):
            return None
        return float(f"{f:.{digits}g}")
    return value


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        # mkstemp makes the file private; give it the usual mode for new files.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(
    path: Path, record: Any, digits: int | None = 6, *, compact: bool = False
) -> None:
    """Write ``record`` as sorted JSON (indented unless ``compact``), atomically.

    ``digits=None`` keeps every float exactly (``repr`` round trip).
    """
    data = clean_json(record, digits) if digits is not None else record
    if compact:
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    else:
        text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    text += "\n"
    atomic_write_bytes(Path(path), text.encode())


def read_json(path: Path) -> Any:
    """Read a JSON file."""
    return json.loads(Path(path).read_text())
