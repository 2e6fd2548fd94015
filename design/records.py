"""JSON records: atomic writes, a stable number format, and the names records and files carry."""

from __future__ import annotations

import hashlib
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
    "RecordError",
    "atomic_write_bytes",
    "atomic_write_json",
    "check_gains_pair",
    "clean_json",
    "file_sha256",
    "is_safe_name",
    "json_bytes",
    "read_json",
    "read_record",
    "remove_stale_parts",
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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def remove_stale_parts(folder: Path) -> list[Path]:
    """Delete the temporary files of writers that died (``.NAME.PID.*.part``).

    A write killed before its rename leaves its temporary file behind; one
    whose process is gone is removed, one of a live process is kept (another
    writer may be at work).  Returns the files removed.
    """
    removed = []
    try:
        entries = list(Path(folder).glob(".*.part"))
    except OSError:
        return removed
    for tmp in entries:
        # .NAME.PID.RANDOM.part: the random part holds no dot.
        parts = tmp.name.split(".")
        pid = int(parts[-3]) if len(parts) >= 5 and parts[-3].isdigit() else None
        if pid is not None and not _pid_alive(pid):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename.

    The temporary file's name carries the writer's process id, so that a
    later write into the folder removes what a killed writer left
    (:func:`remove_stale_parts`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_parts(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.",
                               suffix=".part")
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
    atomic_write_bytes(Path(path), json_bytes(record, digits, compact=compact))


def json_bytes(record: Any, digits: int | None = 6, *, compact: bool = False) -> bytes:
    """The bytes :func:`atomic_write_json` writes for ``record``."""
    data = clean_json(record, digits) if digits is not None else record
    if compact:
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    else:
        text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False)
    return (text + "\n").encode()


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class RecordError(ValueError):
    """A record that is damaged or does not belong with the others; the message says which."""


def read_json(path: Path) -> Any:
    """Read a JSON file."""
    return json.loads(Path(path).read_text())


#: Schema of the scored records: a record of another schema scored its runs by
#: other rules, and is refused rather than mixed with these.  3: the momentum
#: observer's runs, marked as a baseline outside the verdict.  Campaign 4: the
#: estimate's noise and bias in every healthy run, delay quantiles per
#: overload magnitude.  Campaign 5: where each healthy run's estimate peaks
#: (steady motion or transients), and the levels a threshold must clear.
#: Campaign 6: runs scored at learned threshold scales, and the constant
#: scales of the same fit, beside the spec's rule.  Campaign 7: each run's
#: true-load peaks, and what a perfect estimator detects without a false alarm.
#: Sim 4 and campaign 8: a run whose closed loop diverged fails
#: (``closed_loop_finite``) and is not scored in a campaign.
SIM_SCHEMA_VERSION = 4
CAMPAIGN_SCHEMA_VERSION = 8
RECORD_SCHEMA = {"loadwatch.sim": SIM_SCHEMA_VERSION, "loadwatch.campaign": CAMPAIGN_SCHEMA_VERSION}


def read_record(path: Path, kind: str) -> dict[str, Any]:
    """A record of ``kind`` (``"loadwatch.sim"``, ...) or a :class:`RecordError` saying why not."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise RecordError(f"{path.name}: damaged record ({str(exc)[:80]}); re-run the command "
                          "that writes it") from exc
    if not isinstance(data, dict) or data.get("kind") != kind:
        got = data.get("kind") if isinstance(data, dict) else type(data).__name__
        raise RecordError(f"{path.name}: expected a {kind} record, got {str(got)[:40]!r}")
    expected = RECORD_SCHEMA.get(kind)
    if expected is not None and data.get("schema_version") != expected:
        raise RecordError(f"{path.name}: schema_version {str(data.get('schema_version'))[:20]}, "
                          f"expected {expected} (its runs were scored by other rules); re-run the "
                          "command that writes it")
    return data


def check_gains_pair(folder: Path, *, relearning: bool = False) -> None:
    """Refuse a ``gains.json`` that is not the one its ``design.json`` was written with.

    Synthesis writes both, the gains file first; ``design.json`` names the
    gains file's SHA-256 (``gains_sha256``) and, unchanged by learning, that
    of the file as synthesis wrote it, without learned scales
    (``synthesized_gains_sha256``).  A write interrupted between the two, or a
    gains file copied in from another run, leaves a pair that disagrees.

    ``loadwatch learn`` writes the pair again, gains first.  A kill between
    its two writes leaves the synthesis's gains with scales ``design.json``
    does not record: recognised by the second hash, and accepted when
    ``relearning`` (learning starts again from the synthesis's gains and
    rewrites both); every other reader is told to re-run the learning.
    """
    folder = Path(folder)
    gains, design = folder / "gains.json", folder / "design.json"
    if not (gains.is_file() and design.is_file()):
        return
    record = read_record(design, "loadwatch.design")
    expected = record.get("gains_sha256")
    if expected is None or file_sha256(gains) == expected:
        return
    synthesized = record.get("synthesized_gains_sha256")
    digest, learned = _synthesized_sha256(gains)
    if synthesized is not None and digest == synthesized:
        if relearning:
            return
        what = ("holds learned threshold scales design.json does not record (an interrupted "
                "loadwatch learn)" if learned else "is the synthesis's, without the learned "
                "threshold scales design.json records")
        raise RecordError(f"{folder}: gains.json {what}: re-run loadwatch learn")
    raise RecordError(
        f"{folder}: gains.json is not the gains file design.json was written with "
        "(an interrupted synthesis, or a file from another run): re-run loadwatch synthesize"
    )


def _synthesized_sha256(gains: Path) -> tuple[str | None, bool]:
    """SHA-256 of ``gains`` with its learned scales taken out, as synthesis
    writes it (None if the file is not a JSON object), and whether it holds
    learned scales."""
    try:
        data = json.loads(gains.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None, False
    if not isinstance(data, dict) or "learned_thresholds" not in data:
        return None, False
    try:
        text = json_bytes({**data, "learned_thresholds": None}, digits=None)
    except (TypeError, ValueError, RecursionError):  # json.loads reads NaN, which json_bytes refuses
        return None, False
    return hashlib.sha256(text).hexdigest(), data["learned_thresholds"] is not None
