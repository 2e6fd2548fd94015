"""Reading a log (CSV or Parquet) in chunks, with every problem of the data named.

What cannot be read as a log is an error (:class:`LogError`, exit 2) that
names the file, the column, the row and what was expected: a missing or
misnamed column (with the names that come close), a joint count other than
the design's, a cell that is not a number, time stamps that go back, stand
still or come irregularly, an obviously wrong unit (degrees for radians).
What can be read but must not be trusted is flagged, never dropped without
a count: a non-finite value (the monitors reject that sample, as they
reject any hostile sample) and a gap in the time stamps (a new segment: the
monitors restart across it).
"""

from __future__ import annotations

import csv
import difflib
import io
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from design.errors import UsageError
from design.logs.format import (
    METADATA_KEY,
    QUANTITIES,
    REQUIRED,
    TRUTH_QUANTITIES,
    column_name,
    pyarrow_modules,
)

__all__ = ["LogChunk", "LogData", "LogError", "LogFlag", "LogReader", "iter_log", "read_log"]

#: A step of the time stamps beyond this many sample times is a gap (a new
#: segment); between the jitter band and it, the time base is broken.
GAP_FACTOR = 1.5
JITTER = 0.25  # accepted deviation of one step from the sample time (relative)
#: No robot joint turns this fast (rad/s): a velocity above it is in other units.
MAX_JOINT_SPEED_RAD_S = 50.0
DEGREES = 180.0 / math.pi


class LogError(UsageError):
    """A file that cannot be read as a log; the message names the file, column and row."""


@dataclass(frozen=True)
class LogFlag:
    """Data that was read but must not be trusted as it is.

    ``kind`` is ``"non_finite"`` (``rows`` samples of ``column`` are NaN or
    infinite, the first at data row ``first_row``, 1-based) or ``"gap"``
    (the time stamps jump before data row ``first_row``; ``rows`` samples
    are missing).
    """

    kind: str
    column: str
    first_row: int
    rows: int
    detail: str

    def as_dict(self) -> dict[str, Any]:
        """The flag as a JSON record."""
        return {"kind": self.kind, "column": self.column, "first_row": int(self.first_row),
                "rows": int(self.rows), "detail": self.detail}


@dataclass
class LogChunk:
    """Consecutive rows of a log: data rows ``start_row + 1 ..`` (1-based)."""

    start_row: int
    t_s: np.ndarray
    columns: dict[str, np.ndarray]  # quantity -> (rows, n)
    #: 0-based rows of this chunk that start a new segment (after a gap).
    segment_starts: list[int] = field(default_factory=list)


@dataclass
class LogData:
    """A whole log in memory (:func:`read_log`)."""

    path: Path
    n_joints: int
    sample_time_s: float
    t_s: np.ndarray
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any]
    flags: list[LogFlag]
    segments: list[tuple[int, int]]  # 0-based row ranges [start, stop) without a gap
    ignored_columns: list[str]

    def missing(self, quantities: tuple[str, ...]) -> list[str]:
        """The quantities of ``quantities`` the log does not have."""
        return [q for q in quantities if q not in self.columns]


class LogReader:
    """A log opened for reading: its columns resolved, its rows read in chunks.

    Parameters
    ----------
    path:
        A ``.csv`` or ``.parquet`` file in the format of :mod:`design.logs.format`,
        or a ROS 2 bag's folder (:mod:`design.logs.rosbag`).
    n_joints:
        The joints the log must have (the design's); None accepts what it has.
    sample_time_s:
        The controller period the time stamps must keep; None takes the
        log's metadata, else the median step of its first chunk.
    rename:
        Canonical column name -> the file's name for it (``{"q1_rad": "pos_0"}``).
    scale:
        Quantity -> factor applied on reading (``{"q": pi / 180}`` for degrees).
    chunk_rows:
        Rows per chunk.
    topics, joint_names:
        For a ROS 2 bag: its topics per quantity and the joints' order
        (:class:`design.logs.rosbag.BagSource`).
    """

    def __init__(self, path: str | Path, *, n_joints: int | None = None,
                 sample_time_s: float | None = None, rename: dict[str, str] | None = None,
                 scale: dict[str, float] | None = None, chunk_rows: int = 65536,
                 topics: dict[str, str] | None = None, joint_names: list[str] | None = None) -> None:
        self.path = Path(path)
        self.kind = "rosbag2" if (self.path / "metadata.yaml").is_file() else self.path.suffix.lower()
        if self.kind not in (".csv", ".parquet", "rosbag2"):
            raise LogError(f"log {str(self.path)!r}: expected a file ending in .csv or .parquet, "
                           "or a ROS 2 bag's folder")
        if self.kind != "rosbag2" and not self.path.is_file():
            raise LogError(f"log {str(self.path)!r}: no such file")
        self._bag = None
        if self.kind == "rosbag2":
            from design.logs.rosbag import BagSource

            try:
                self._bag = BagSource(self.path, topics, joint_names)
            except UsageError as exc:
                raise LogError(str(exc)) from exc
        self.chunk_rows = max(1, int(chunk_rows))
        self._rename = dict(rename or {})
        for key, value in (scale or {}).items():
            if key not in QUANTITIES:
                raise LogError(f"scale: {key!r}: expected one of {', '.join(QUANTITIES)}")
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value != 0):
                raise LogError(f"scale.{key}: {value!r}: expected a finite non-zero factor")
        self._scale = dict(scale or {})
        self.metadata, self.header, self._data_line = self._read_header()
        self.n_joints = self._count_joints(n_joints)
        self._index, self.ignored_columns = self._resolve()
        given = sample_time_s if sample_time_s is not None else self.metadata.get("sample_time_s")
        if given is not None and not (isinstance(given, (int, float)) and math.isfinite(given) and given > 0):
            raise LogError(f"log {self.path.name}: sample_time_s {given!r}: expected a positive time (s)")
        self.sample_time_s: float | None = float(given) if given is not None else None
        self.flags: list[LogFlag] = []
        self.rows = 0

    @property
    def quantities(self) -> list[str]:
        """The quantities the log has for every joint (``q``, ``qd``, ...; not ``t_s``)."""
        return [q for q in self._index if q != "t_s"]

    # ----------------------------------------------------------------- header
    def _read_header(self) -> tuple[dict[str, Any], list[str], int]:
        meta: dict[str, Any] = {}
        if self._bag is not None:
            return dict(self._bag.metadata), list(self._bag.header), 0
        if self.kind == ".parquet":
            _, pq = pyarrow_modules(f"log {self.path.name}")
            try:
                schema = pq.read_schema(self.path)
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
                raise LogError(f"log {self.path.name}: not a readable Parquet file ({exc})") from exc
            raw = (schema.metadata or {}).get(METADATA_KEY.encode())
            if raw is not None:
                meta = self._metadata(raw.decode("utf-8", "replace"))
            return meta, list(schema.names), 0
        try:
            with self.path.open(encoding="utf-8-sig", newline="") as f:  # -sig: a spreadsheet's BOM
                first = f.readline()
                line = 1
                if first.startswith("#"):
                    text = first[1:].strip()
                    if text.startswith(METADATA_KEY):
                        meta = self._metadata(text[len(METADATA_KEY):])
                    first = f.readline()
                    line = 2
        except UnicodeDecodeError as exc:
            raise LogError(f"log {self.path.name}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
        header = next(csv.reader([first]), [])
        if not header:
            raise LogError(f"log {self.path.name}: line {line}: expected the header row (t_s, q1_rad, ...)")
        return meta, [h.strip() for h in header], line

    def _metadata(self, text: str) -> dict[str, Any]:
        try:
            meta = json.loads(text)
        except ValueError as exc:
            raise LogError(f"log {self.path.name}: metadata: not JSON ({exc})") from exc
        if not isinstance(meta, dict):
            raise LogError(f"log {self.path.name}: metadata: expected a JSON object")
        version = meta.get("version")
        if version != 1:
            raise LogError(f"log {self.path.name}: metadata.version {version!r}: expected 1")
        return meta

    def _name(self, canonical: str) -> str:
        return self._rename.get(canonical, canonical)

    def _missing(self, canonical: str, meaning: str) -> LogError:
        name = self._name(canonical)
        close = difflib.get_close_matches(name, self.header, n=3, cutoff=0.6)
        hint = f"; close: {', '.join(close)}" if close else ""
        return LogError(f"log {self.path.name}: missing column {name!r} ({meaning}){hint}; "
                        f"columns are {', '.join(self.header[:12])}{' ...' if len(self.header) > 12 else ''}")

    def _count_joints(self, expected: int | None) -> int:
        present = set(self.header)
        if self._name("t_s") not in present:
            raise self._missing("t_s", "time, s")
        n = 0
        while self._name(column_name("q", n + 1)) in present:
            n += 1
        if n == 0:
            raise self._missing(column_name("q", 1), "measured position of joint 1, rad")
        meta_n = self.metadata.get("n_joints")
        if meta_n is not None and meta_n != n:
            raise LogError(f"log {self.path.name}: metadata.n_joints {meta_n!r}: the columns give {n} "
                           f"joints ({column_name('q', 1)} .. {column_name('q', n)})")
        if expected is not None and n != expected:
            raise LogError(f"log {self.path.name}: {n} joints ({column_name('q', 1)} .. "
                           f"{column_name('q', n)}): expected {expected}, the design's")
        return n

    def _resolve(self) -> tuple[dict[str, list[int]], list[str]]:
        seen: set[str] = set()
        for name in self.header:
            if name in seen:
                raise LogError(f"log {self.path.name}: column {name!r} appears twice in the header: "
                               "expected each column once")
            seen.add(name)
        known = {"t_s"} | {column_name(q, j + 1) for q in {**QUANTITIES, **TRUTH_QUANTITIES}
                           for j in range(self.n_joints)}
        for key in self._rename:
            if key not in known:
                raise LogError(f"rename: {key!r}: expected a column of the format ({column_name('q', 1)}, "
                               f"{column_name('qd', 1)}, ...; README: Robot logs)")
        where = {name: i for i, name in enumerate(self.header)}
        used = {where[self._name("t_s")]}
        index: dict[str, list[int]] = {"t_s": [where[self._name("t_s")]]}
        for quantity, (unit, meaning) in {**QUANTITIES, **TRUTH_QUANTITIES}.items():
            names = [self._name(column_name(quantity, j + 1)) for j in range(self.n_joints)]
            found = [name in where for name in names]
            if not any(found):
                if quantity in REQUIRED:
                    raise self._missing(names[0], f"{meaning}, {unit}")
                continue
            if not all(found):
                gone = names[found.index(False)]
                raise self._missing(gone, f"{meaning}, {unit}: the log has it for other joints")
            index[quantity] = [where[name] for name in names]
            used.update(index[quantity])
        ignored = [name for i, name in enumerate(self.header) if i not in used]
        return index, ignored

    # ------------------------------------------------------------------- rows
    def _raw_chunks(self) -> Iterator[np.ndarray]:
        wanted = sorted({i for cols in self._index.values() for i in cols})
        if self._bag is not None:
            yield from self._bag.blocks(self.chunk_rows)
            return
        if self.kind == ".parquet":
            pa, pq = pyarrow_modules(f"log {self.path.name}")
            # Without pre-buffering: pyarrow would keep what it read ahead, growing with the file.
            pf = pq.ParquetFile(self.path, pre_buffer=False)
            names = [self.header[i] for i in wanted]
            for name in names:
                t = pf.schema_arrow.field(name).type
                if not (pa.types.is_floating(t) or pa.types.is_integer(t)):
                    raise LogError(f"log {self.path.name}: column {name!r} holds {t}: expected numbers")
            for batch in pf.iter_batches(batch_size=self.chunk_rows, columns=names, use_threads=False):
                block = np.full((batch.num_rows, len(self.header)), np.nan)
                for k, i in enumerate(wanted):
                    block[:, i] = batch.column(k).to_numpy(zero_copy_only=False).astype(float)
                # Let go of this batch and block before the next is decoded: one in memory at a time.
                del batch
                yield block
                del block
            return
        with self.path.open(encoding="utf-8-sig", newline="") as f:
            for _ in range(self._data_line):
                f.readline()
            line = self._data_line
            while True:
                lines = [f.readline() for _ in range(self.chunk_rows)]
                lines = [x for x in lines if x]
                if not lines:
                    return
                yield self._parse(lines, line)
                line += len(lines)

    def _parse(self, lines: list[str], before: int) -> np.ndarray:
        """Rows of CSV text as floats; a bad cell named by column and line of the file.

        The fast path is numpy's parser; where it fails (quoted cells, say),
        the csv module reads the rows and each cell is converted on its own.
        """
        width = len(self.header)
        try:
            block = np.loadtxt(io.StringIO("".join(lines)), delimiter=",", ndmin=2, dtype=float,
                               comments=None)
            if block.shape == (sum(1 for x in lines if x.strip()), width):
                return block
        except ValueError:
            pass
        rows = []
        for k, row in enumerate(csv.reader(lines)):
            line = before + k + 1
            if not row or (len(row) == 1 and not row[0].strip()):
                continue  # a blank line, as numpy's parser skips it
            if len(row) != width:
                raise LogError(f"log {self.path.name}: line {line} of the file: {len(row)} cells, "
                               f"expected {width} (one per header column)")
            values = []
            for i, cell in enumerate(row):
                try:
                    values.append(float(cell))
                except ValueError:
                    raise LogError(f"log {self.path.name}: line {line} of the file, column "
                                   f"{self.header[i]!r}: {cell[:40]!r}: expected a number") from None
            rows.append(values)
        return np.array(rows, dtype=float).reshape(-1, width)

    def chunks(self) -> Iterator[LogChunk]:
        """The log's rows, checked, chunk by chunk (flags gather in :attr:`flags`)."""
        last_t: float | None = None
        non_finite: dict[str, list[int]] = {}
        row = 0
        for block in self._raw_chunks():
            t = block[:, self._index["t_s"][0]]
            cols = {}
            for quantity, idx in self._index.items():
                if quantity == "t_s":
                    continue
                values = block[:, idx]
                if quantity in self._scale:
                    values = values * self._scale[quantity]
                cols[quantity] = values
            starts = self._check_time(t, row, last_t)
            for quantity, values in cols.items():
                bad = ~np.isfinite(values)
                for j in np.flatnonzero(bad.any(axis=0)):
                    name = self._name(column_name(quantity, j + 1))
                    entry = non_finite.setdefault(name, [row + int(np.argmax(bad[:, j])) + 1, 0])
                    entry[1] += int(bad[:, j].sum())
            self._check_units(t, cols, row)
            last_t = float(t[-1])
            size = t.size
            yield LogChunk(row, t, cols, starts)
            # Drop this chunk's arrays before the next block is read (the
            # consumer has let go of its LogChunk by then): one chunk in memory.
            del block, t, cols, values, bad
            row += size
        self.rows = row
        if row == 0:
            raise LogError(f"log {self.path.name}: no data rows")
        self.flags += [LogFlag("non_finite", name, first, count,
                               f"{count} samples NaN or infinite, the first at row {first}")
                       for name, (first, count) in sorted(non_finite.items())]

    def _check_time(self, t: np.ndarray, row: int, last_t: float | None) -> list[int]:
        name = self._name("t_s")
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise LogError(f"log {self.path.name}: column {name!r}, row {row + bad[0] + 1}: "
                           f"{t[bad[0]]}: expected a finite time (s)")
        full = t if last_t is None else np.concatenate([[last_t], t])
        dt = np.diff(full)
        offset = row - (0 if last_t is None else 1)  # row of full[0], 0-based
        if self.sample_time_s is None:
            if not dt.size or not (np.median(dt) > 0):
                raise LogError(f"log {self.path.name}: column {name!r}: cannot tell the sample time "
                               "from the time stamps; give sample_time_s")
            self.sample_time_s = float(np.median(dt))
        T = self.sample_time_s
        back = np.flatnonzero(dt <= 0)
        if back.size:
            k = offset + back[0] + 1  # 0-based row of the offending stamp
            raise LogError(f"log {self.path.name}: column {name!r}, row {k + 1}: "
                           f"{float(full[back[0] + 1]):.12g} s after {float(full[back[0]]):.12g} s: "
                           "expected strictly increasing time stamps")
        odd = np.flatnonzero((np.abs(dt - T) > JITTER * T) & (dt <= GAP_FACTOR * T))
        if odd.size:
            k = offset + odd[0] + 1
            raise LogError(f"log {self.path.name}: column {name!r}, row {k + 1}: a step of "
                           f"{dt[odd[0]]:.6g} s: expected the sample time {T:.6g} s (within "
                           f"{100 * JITTER:.0f} %), or a gap of more than {GAP_FACTOR:g} of it")
        starts = []
        for g in np.flatnonzero(dt > GAP_FACTOR * T):
            k = int(offset + g + 1)
            missing = int(round(dt[g] / T)) - 1
            self.flags.append(LogFlag("gap", name, k + 1, missing,
                                      f"{dt[g]:.6g} s without samples before row {k + 1} "
                                      f"(about {missing} missing); the monitors restart there"))
            starts.append(k - row)
        return starts

    def _check_units(self, t: np.ndarray, cols: dict[str, np.ndarray], row: int) -> None:
        """Degrees for radians: a sustained impossible speed, or a position whose rate is
        57.3 (or 1/57.3) times the velocity, fitted over clearly moving samples."""
        q, qd = cols["q"], cols["qd"]
        for j in range(self.n_joints):
            v = qd[:, j]
            finite = np.isfinite(v)
            fast = np.flatnonzero(finite & (np.abs(v) > MAX_JOINT_SPEED_RAD_S))
            # One glitch is the monitors' to reject; a joint that keeps "turning" this fast is in other units.
            if fast.size > max(10, 0.01 * finite.sum()):
                name = self._name(column_name("qd", j + 1))
                raise LogError(
                    f"log {self.path.name}: column {name!r}, rows {row + 1}..{row + t.size}: {fast.size} "
                    f"samples above {MAX_JOINT_SPEED_RAD_S:g} rad/s (up to {np.abs(v[fast]).max():.6g}): "
                    "expected rad/s, and no joint turns that fast (degrees per second? scale qd by pi/180)")
            if t.size < 3:
                continue
            with np.errstate(invalid="ignore", over="ignore"):  # inf - inf: a flagged value, dropped below
                rate = np.diff(q[:, j]) / np.diff(t)
                mid = 0.5 * (v[1:] + v[:-1])
            moving = np.isfinite(rate) & np.isfinite(mid) & (np.abs(mid) > 0.2)
            if moving.sum() < 50:
                continue
            x, y = mid[moving], rate[moving]
            # Judge only where the rate follows the velocity (not noise at rest, not a wrap).
            keep = np.abs(y) < 1.2 * MAX_JOINT_SPEED_RAD_S * DEGREES  # a radian wrap: 2 pi per sample
            x, y = x[keep], y[keep]
            if x.size < 50 or np.std(x) == 0 or np.std(y) == 0 or np.corrcoef(x, y)[0, 1] < 0.9:
                continue
            ratio = float(np.dot(x, y) / np.dot(x, x))
            for factor, which, hint in ((DEGREES, "q", "positions in degrees? scale q by pi/180"),
                                        (1 / DEGREES, "qd", "velocities in degrees per second? "
                                                            "scale qd by pi/180")):
                if 0.6 * factor < ratio < 1.6 * factor:
                    name = self._name(column_name(which, j + 1))
                    raise LogError(
                        f"log {self.path.name}: column {name!r}, rows {row + 1}..{row + t.size}: the "
                        f"position changes {ratio:.3g} times as fast as the velocity says: expected "
                        f"about 1 ({hint})")


def iter_log(path: str | Path, **options: Any) -> tuple[LogReader, Iterator[LogChunk]]:
    """Open ``path`` (:class:`LogReader` options) and iterate over its checked chunks."""
    reader = LogReader(path, **options)
    return reader, reader.chunks()


def read_log(path: str | Path, **options: Any) -> LogData:
    """The whole log at ``path``, checked (:class:`LogReader` options)."""
    reader = LogReader(path, **options)
    chunks = list(reader.chunks())
    t = np.concatenate([c.t_s for c in chunks])
    columns = {q: np.concatenate([c.columns[q] for c in chunks]) for q in chunks[0].columns}
    starts = sorted({0, *(c.start_row + s for c in chunks for s in c.segment_starts)})
    segments = list(zip(starts, [*starts[1:], t.size], strict=True))
    assert reader.sample_time_s is not None
    return LogData(reader.path, reader.n_joints, reader.sample_time_s, t, columns, reader.metadata,
                   reader.flags, segments, reader.ignored_columns)
