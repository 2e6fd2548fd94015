"""JSON records: atomic writes, a stable number format, and the names records and files carry."""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "SAFE_NAME_MAX",
    "SAFE_NAME_PATTERN",
    "SAFE_NAME_TEXT",
    "atomic_write_bytes",
    "atomic_write_json",
    "clean_json",
    "is_safe_name",
    "read_json",
]

# Spec and scenario names become folder and file names and appear in generated
# C: a safe alphabet (no separator, no leading dot, nothing that ends a C
# comment or string), bounded in length.
SAFE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
SAFE_NAME_MAX = 100
SAFE_NAME_TEXT = (f"letters, digits, '-', '_' or '.', starting with a letter or digit, "
                  f"at most {SAFE_NAME_MAX} (a file name)")
_SAFE_NAME = re.compile(SAFE_NAME_PATTERN)


def is_safe_name(value: object) -> bool:
    """Whether ``value`` is a safe name (:data:`SAFE_NAME_PATTERN`, :data:`SAFE_NAME_MAX`)."""
    return isinstance(value, str) and len(value) <= SAFE_NAME_MAX and bool(
        _SAFE_NAME.fullmatch(value))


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
