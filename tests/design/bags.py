"""A ROS 2 bag written from log columns, for the tests that read bags (needs rosbags)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_bag(path: Path, t, cols, names=("shoulder", "elbow"), skip_tau_pid_at=()):
    """JointState per sample; qdd_d and tau_pid as Float64MultiArray 50 us later (bag time)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    Array, Layout = ts.types["std_msgs/msg/Float64MultiArray"], ts.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(path, version=9) as w:
        js = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
        arr = {q: w.add_connection(f"/{q}", Array.__msgtype__, typestore=ts) for q in ("qdd_d", "tau_pid")}
        for k in range(t.size):
            ns = int(round(t[k] * 1e9)) + 1_000_000_000
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            msg = JointState(header=Header(stamp=stamp, frame_id=""), name=list(names),
                             position=cols["q"][k].copy(), velocity=cols["qd"][k].copy(),
                             effort=np.array([], dtype=float))
            w.write(js, ns, ts.serialize_cdr(msg, JointState.__msgtype__))
            for q, conn in arr.items():
                if q == "tau_pid" and k in skip_tau_pid_at:
                    continue
                m = Array(layout=Layout(dim=[], data_offset=0), data=cols[q][k].copy())
                w.write(conn, ns + 50_000, ts.serialize_cdr(m, Array.__msgtype__))
