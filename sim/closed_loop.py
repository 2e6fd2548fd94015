"""Sampled-data closed loop: controller and monitors at T_s, plant in between.

Each sample ``k`` (``t_k = k T_s``): the sensors return ``q, q'`` plus white
noise; the computed-torque controller (eq 2) produces ``tau_k``; every load
monitor steps on what the controller knew; then the plant advances one
sample with ``tau_k``, the true load ``tau_L,k`` and the collision force
``f_k`` held (zero-order hold), using its own, true, parameters.  The plant is
passed in, so this module never sees a symbolic model.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from observers import LoadMonitor, SampleFault
from sim.controller import ComputedTorqueController
from sim.faults import Fault, end_effector_force, load_multiplier
from sim.native import FloatArray
from sim.trajectory import PhaseTrajectory

__all__ = ["CompiledPlant", "MonitorLog", "Plant", "Scenario", "SimResult", "run_closed_loop"]


class Plant(Protocol):
    """A plant the closed loop can drive.

    The state is ``x = [q, q', z]`` (z: LuGre bristle states).
    """

    n: int

    def initial_state(self, q0: FloatArray, qdot0: FloatArray) -> FloatArray:
        """State at rest-bristles for the given positions and velocities."""

    def advance(
        self, x: FloatArray, tau: FloatArray, tau_L: FloatArray, force: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``(x_next, tau_F)`` after one sample; ``tau_F`` at the sample start."""


class CompiledPlant:
    """A :class:`Plant` over a compiled one-sample function.

    Parameters
    ----------
    sample_function:
        Buffers interface (:class:`sim.native.NativeFunction`) with inputs
        ``[x, tau, tau_L, f]`` and outputs ``[x_next, tau_F]``; a fifth input
        is the plant's parameter vector (see :meth:`set_parameters`).
    n:
        Number of joints.
    parameters:
        Initial parameter vector for a parametric function.
    """

    def __init__(self, sample_function: object, n: int, parameters: FloatArray | None = None) -> None:
        self._f = sample_function
        self.n = int(n)
        inputs = sample_function.inputs  # type: ignore[attr-defined]
        self._x, self._tau, self._tl, self._force = inputs[:4]
        self._p = inputs[4] if len(inputs) > 4 else None
        self._x_next, self._tau_F = sample_function.outputs  # type: ignore[attr-defined]
        if self._x.shape != (3 * n,):
            raise ValueError(f"plant state: expected shape ({3 * n},), got {self._x.shape}")
        if parameters is not None:
            self.set_parameters(parameters)
        self.default_parameters = None if self._p is None else self._p.copy()

    def set_parameters(self, parameters: FloatArray) -> None:
        """Set the true plant's parameters (a parametric function only)."""
        if self._p is None:
            raise ValueError("this plant function takes no parameters")
        values = np.asarray(parameters, dtype=float)
        if values.shape != self._p.shape or not np.all(np.isfinite(values)):
            raise ValueError(f"plant parameters: expected {self._p.shape} finite values")
        self._p[:] = values

    def initial_state(self, q0: FloatArray, qdot0: FloatArray) -> FloatArray:
        """``[q0, qdot0, 0]``: bristles unloaded."""
        return np.concatenate([q0, qdot0, np.zeros(self.n)])

    def advance(
        self, x: FloatArray, tau: FloatArray, tau_L: FloatArray, force: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """One sample of the plant (ZOH inputs)."""
        self._x[:] = x
        self._tau[:] = tau
        self._tl[:] = tau_L
        self._force[:] = force
        self._f.call()  # type: ignore[attr-defined]
        return self._x_next, self._tau_F


@dataclass(frozen=True)
class Scenario:
    """Everything that defines one run apart from plant, controller and monitors."""

    name: str
    duration_s: float
    sample_time_s: float
    trajectory: PhaseTrajectory
    nominal_load_Nm: FloatArray
    load_noise_std_Nm: FloatArray
    position_noise_std_rad: float
    velocity_noise_std_rad_s: float
    faults: tuple[Fault, ...]
    seed: int
    force_dim: int = 2  # end-effector force entries: 2 in the plane, 3 for a spatial arm

    @property
    def n_samples(self) -> int:
        """Number of controller samples."""
        return int(round(self.duration_s / self.sample_time_s))

    def times(self) -> FloatArray:
        """Sample instants ``t_k = k T_s``."""
        return np.arange(self.n_samples) * self.sample_time_s

    def random_streams(self) -> tuple[np.random.Generator, np.random.Generator]:
        """Independent generators for load noise and measurement noise.

        Seeded by ``(seed, crc32(name))``: the same spec seed gives the same
        noise in a scenario whatever other scenarios exist, and every
        controller variant of a scenario sees the same noise.
        """
        root = np.random.SeedSequence(self.seed, spawn_key=(zlib.crc32(self.name.encode()),))
        load_seq, meas_seq = root.spawn(2)
        return np.random.default_rng(load_seq), np.random.default_rng(meas_seq)

    def signals(self) -> dict[str, FloatArray]:
        """References, true loads, collision forces and sensor noise, per sample."""
        t = self.times()
        n = self.trajectory.n_joints
        q_d, qd_d, qdd_d = self.trajectory.evaluate(t)
        load_rng, meas_rng = self.random_streams()
        nominal = self.nominal_load_Nm * load_multiplier(self.faults, t, n)
        noise = load_rng.standard_normal((t.size, n)) * self.load_noise_std_Nm
        # Joint loads are non-negative (eq 7 assumes tau_L >= 0).
        tau_L = np.maximum(nominal + noise, 0.0)
        q_noise = meas_rng.standard_normal((t.size, n)) * self.position_noise_std_rad
        v_noise = meas_rng.standard_normal((t.size, n)) * self.velocity_noise_std_rad_s
        return {
            "t": t,
            "q_d": q_d,
            "qd_d": qd_d,
            "qdd_d": qdd_d,
            "tau_L": tau_L,
            "tau_L_clean": nominal,
            "force": end_effector_force(self.faults, t, self.force_dim),
            "q_noise": q_noise,
            "qd_noise": v_noise,
        }


@dataclass
class MonitorLog:
    """Per-sample record of one load monitor."""

    estimate: FloatArray
    limit: FloatArray
    alarm: np.ndarray
    observable: np.ndarray
    incident: np.ndarray
    #: Per sample: the estimator ran on a certified gain (with every joint
    #: in the band, the empty pattern's).  ``None`` for a monitor without cells.
    certified: np.ndarray | None = None
    #: Per sample: the monitor dropped it (a hostile sample, or in a simulation
    #: a value out of range: the loop diverged); kept by a replay and by both loops.
    rejected: np.ndarray | None = None

    @classmethod
    def allocate(cls, N: int, n: int, *, certified: bool) -> MonitorLog:
        """Uninitialised arrays for ``N`` samples of ``n`` joints."""
        return cls(estimate=np.empty((N, n)), limit=np.empty((N, n)),
                   alarm=np.empty((N, n), dtype=bool), observable=np.empty((N, n), dtype=bool),
                   incident=np.empty(N, dtype=np.int8),
                   certified=np.empty(N, dtype=bool) if certified else None,
                   rejected=np.empty(N, dtype=bool))


@dataclass
class SimResult:
    """Per-sample record of a closed-loop run (rows are samples)."""

    scenario: Scenario
    controller: str
    signals: dict[str, FloatArray]
    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    tau_pid: FloatArray
    tau_F: FloatArray
    monitors: dict[str, MonitorLog] = field(default_factory=dict)

    @property
    def t(self) -> FloatArray:
        """Sample instants."""
        return self.signals["t"]

    @property
    def tracking_error(self) -> FloatArray:
        """``q_d - q`` (true positions)."""
        return self.signals["q_d"] - self.q


def run_closed_loop(
    plant: Plant,
    controller: ComputedTorqueController,
    monitors: Sequence[LoadMonitor],
    scenario: Scenario,
    *,
    controller_name: str = "",
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Simulate one scenario.

    Parameters
    ----------
    plant:
        The true plant.
    controller:
        Computed-torque controller with the model it believes in.
    monitors:
        Load monitors stepped every sample (reset first).
    scenario:
        Trajectory, loads, faults, noise and seed.
    controller_name:
        Label stored in the result.
    progress:
        Called as ``progress(k, N)`` about a hundred times.

    Returns
    -------
    SimResult
        Everything logged, true and estimated.
    """
    n = plant.n
    sig = scenario.signals()
    N = sig["t"].size
    controller.reset()
    for m in monitors:
        m.reset()
    logs = {m.name: MonitorLog.allocate(N, n, certified=hasattr(m.estimator, "certified"))
            for m in monitors}
    pairs = [(m, logs[m.name]) for m in monitors]
    q_log = np.empty((N, n))
    qd_log = np.empty((N, n))
    tau_log = np.empty((N, n))
    pid_log = np.empty((N, n))
    fric_log = np.empty((N, n))
    q_d, qd_d, qdd_d = sig["q_d"], sig["qd_d"], sig["qdd_d"]
    q_meas = sig["q_noise"]
    qd_meas = sig["qd_noise"]
    tau_L, force = sig["tau_L"], sig["force"]
    x = plant.initial_state(q_d[0], qd_d[0])
    every = max(1, N // 100)
    for k in range(N):
        q = x[:n]
        qd = x[n : 2 * n]
        q_log[k] = q
        qd_log[k] = qd
        tau = controller.step(q + q_meas[k], qd + qd_meas[k], q_d[k], qd_d[k], qdd_d[k])
        sample = controller.sample
        for m, log in pairs:
            log.alarm[k] = m.step(sample)
            log.estimate[k] = m.estimator.estimate
            log.limit[k] = m.limits
            log.observable[k] = m.estimator.observable
            log.incident[k] = m.detector.incident
            if log.certified is not None:
                log.certified[k] = m.estimator.certified
            log.rejected[k] = m.sample_fault != SampleFault.NONE
        tau_log[k] = tau
        pid_log[k] = sample.tau_pid
        x_next, tau_F = plant.advance(x, tau, tau_L[k], force[k])
        fric_log[k] = tau_F
        x = x_next.copy()
        if progress is not None and k % every == 0:
            progress(k, N)
    if progress is not None:
        progress(N, N)
    return SimResult(
        scenario=scenario,
        controller=controller_name,
        signals=sig,
        q=q_log,
        qd=qd_log,
        tau=tau_log,
        tau_pid=pid_log,
        tau_F=fric_log,
        monitors=logs,
    )
