"""ROS 2 bags as logs (the ``rosbags`` library: ``pip install '.[logs]'``).

One row per ``sensor_msgs/msg/JointState`` message of the joint-state topic:
its header stamp is ``t_s``, ``position`` and ``velocity`` the measured
``q`` and ``q'`` (in the joints' order of the first message, or of
``joint_names``) and a non-empty ``effort`` the measured motor torque
(``tau_motor``).  The controller's other quantities come from topics of
``std_msgs/msg/Float64MultiArray`` (one value per joint), named per quantity
(``{"tau": "/commanded_torque", "qdd_d": "/reference_acceleration",
"tau_pid": ...}``); each message is matched to the joint state whose bag
time is nearest, within ``match_tolerance_s``.  A row a topic has no message
for gets NaN there (flagged and counted by the reader, never filled in).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from design.errors import UsageError
from design.logs.format import column_name

__all__ = ["JOINT_STATE", "MULTI_ARRAY", "BagSource"]

JOINT_STATE = "sensor_msgs/msg/JointState"
MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
DEFAULT_JOINT_STATES = "/joint_states"


def _rosbags(field: str) -> tuple[Any, Any, Any]:
    try:
        from rosbags.rosbag2 import Reader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise UsageError(f"{field}: ROS 2 bags need rosbags: pip install 'loadwatch[logs]' "
                         "(from a checkout: pip install '.[logs]')") from exc
    return Reader, Stores, get_typestore


class BagSource:
    """A ROS 2 bag's messages as rows of log columns, in order and in blocks.

    Parameters
    ----------
    path:
        The bag's folder (with ``metadata.yaml``).
    topics:
        ``"joint_states"`` -> the JointState topic (default ``/joint_states``),
        and quantity (``tau``, ``qdd_d``, ``tau_pid``, ``tau_motor``, ``temp``, ``load``)
        -> a Float64MultiArray topic.
    joint_names:
        The joints in the log's order (default: the first message's order).
    match_tolerance_s:
        How far a Float64MultiArray message may be from its joint state (bag time).
    """

    def __init__(self, path: Path, topics: dict[str, str] | None = None,
                 joint_names: list[str] | None = None, match_tolerance_s: float = 2e-4) -> None:
        Reader, Stores, get_typestore = _rosbags(f"log {path.name}")
        self.path = path
        self.topics = {"joint_states": DEFAULT_JOINT_STATES, **(topics or {})}
        self.tolerance_ns = int(match_tolerance_s * 1e9)
        self._Reader = Reader
        self._store = get_typestore(Stores.ROS2_HUMBLE)
        try:
            reader = Reader(path)
            reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for a bad bag
            raise UsageError(f"log {path.name}: not a readable ROS 2 bag ({exc})") from exc
        try:
            by_topic = {c.topic: c for c in reader.connections}
            expected = {"joint_states": JOINT_STATE}
            expected.update({q: MULTI_ARRAY for q in self.topics if q != "joint_states"})
            for role, topic in self.topics.items():
                conn = by_topic.get(topic)
                if conn is None:
                    raise UsageError(f"log {path.name}: topic {topic!r} ({role}) is not in the bag; "
                                     f"its topics are {', '.join(sorted(by_topic)) or 'none'}")
                if conn.msgtype != expected[role]:
                    raise UsageError(f"log {path.name}: topic {topic!r} ({role}) holds {conn.msgtype}: "
                                     f"expected {expected[role]}")
            first = next(reader.messages([by_topic[self.topics["joint_states"]]]), None)
            if first is None:
                raise UsageError(f"log {path.name}: no message on {self.topics['joint_states']!r}")
            msg = self._store.deserialize_cdr(first[2], JOINT_STATE)
        finally:
            reader.close()
        names = list(msg.name)
        self.n_names = len(names)
        self.joint_names = list(joint_names) if joint_names else names
        missing = [j for j in self.joint_names if j not in names]
        if missing:
            raise UsageError(f"log {path.name}: joint {missing[0]!r} is not in the joint states "
                             f"(they name {', '.join(names)})")
        self.order = [names.index(j) for j in self.joint_names]
        self.with_effort = len(msg.effort) == len(names) and len(names) > 0
        self.quantities = ["q", "qd", *(["tau_motor"] if self.with_effort else []),
                           *[q for q in self.topics if q not in ("joint_states", "tau_motor")]]
        n = len(self.joint_names)
        self.header = ["t_s"] + [column_name(q, j + 1) for q in self.quantities for j in range(n)]
        self.metadata: dict[str, Any] = {"version": 1, "n_joints": n, "source": "rosbag2",
                                         "joint_names": self.joint_names, "topics": self.topics}

    def blocks(self, rows: int) -> Iterator[np.ndarray]:
        """Rows of :attr:`header`, ``rows`` at a time."""
        n = len(self.joint_names)
        width = len(self.header)
        pending: deque[tuple[int, np.ndarray]] = deque()  # (bag time, row) awaiting late matches
        out: list[np.ndarray] = []
        topic_role = {t: r for r, t in self.topics.items()}
        reader = self._Reader(self.path)
        reader.open()
        try:
            conns = [c for c in reader.connections if c.topic in topic_role]
            for conn, stamp, raw in reader.messages(conns):
                role = topic_role[conn.topic]
                if role == "joint_states":
                    msg = self._store.deserialize_cdr(raw, JOINT_STATE)
                    row = np.full(width, np.nan)
                    row[0] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                    for k, values in enumerate((msg.position, msg.velocity,
                                                *((msg.effort,) if self.with_effort else ()))):
                        v = np.asarray(values, dtype=float)
                        if v.size == self.n_names:  # else left NaN: flagged by the reader
                            row[1 + k * n: 1 + (k + 1) * n] = v[self.order]
                    pending.append((stamp, row))
                else:
                    msg = self._store.deserialize_cdr(raw, MULTI_ARRAY)
                    best = min(pending, key=lambda p: abs(p[0] - stamp), default=None)
                    if best is not None and abs(best[0] - stamp) <= self.tolerance_ns:
                        v = np.asarray(msg.data, dtype=float)
                        if v.size == n:
                            k = self.quantities.index(role)
                            best[1][1 + k * n: 1 + (k + 1) * n] = v
                # A joint state no later message can match any more is complete.
                while pending and pending[0][0] < stamp - self.tolerance_ns:
                    out.append(pending.popleft()[1])
                if len(out) >= rows:
                    yield np.vstack(out)
                    out = []
        finally:
            reader.close()
        out.extend(r for _, r in pending)
        if out:
            yield np.vstack(out)
