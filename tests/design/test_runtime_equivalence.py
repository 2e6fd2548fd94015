"""The runtime monitors as built from a spec reproduce the reference runtime.

``tests/observers/reference_runtime.py`` is a verbatim copy of the numpy
runtime before it was rewritten for speed.  Here it runs next to the
monitors of ``design.assemble.build_monitors`` with the gains that
``loadwatch synthesize`` certified for the built-in examples (constant
thresholds on ``paper-2dof``, the model-error envelope on
``paper-2dof-vertical-mass``), on the samples of closed-loop runs and on a
long random stream.  The numpy-only counterpart with hand-made gains is
``tests/observers/test_reference_equivalence.py``.
"""

from __future__ import annotations

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

from design.assembly.monitors import build_monitors
from design.assembly.plant import build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.spec import ConstantThreshold as ConstantThresholdSpec
from design.spec import load_spec
from observers import load_gains
from sim.closed_loop import run_closed_loop
from sim.recording import SampleRecorder

EXAMPLES = ["paper-2dof", "paper-2dof-vertical-mass"]



REF = eq.load_reference()


def _reference_monitors(spec, gains):
    """``build_monitors`` with the reference classes (same parameters, same order)."""
    new_dob, new_pi, *_ = build_monitors(spec, gains)  # the reference has no baselines
    thr = spec.detector.threshold

    def threshold(alpha):
        if isinstance(thr, ConstantThresholdSpec):
            return REF.ConstantThreshold(thr.tau_Lmax_Nm)
        b = thr.bounds
        return REF.EnvelopeThreshold(thr.base_Nm, inertia=b.inertia, mass=b.mass,
                                     friction=b.friction, load_friction=b.load_friction,
                                     filter_alpha=alpha)

    def detector(new):
        return REF.OverloadDetector(new.n, release_ratio=new.release_ratio,
                                    persistence_samples=new.persistence,
                                    collision_window_samples=new.window)

    est = new_dob.estimator
    lg, band = est.load_gain, est.band
    dob = REF.DisturbanceObserver(est.kd, est.sample_time_s, REF.LoadGain(lg.F_CL, lg.F_SCL, lg.qs),
                                  REF.LowVelocityBand(band.enter, band.exit, band.dwell))
    # The reference reads the gains schema of its time (the fields it reads are unchanged).
    pi = REF.PIObserver({**gains, "schema_version": 1}, expected_spec_sha256=spec.sha256,
                        sample_time_s=est.sample_time_s)
    return [new_dob, new_pi], [
        REF.LoadMonitor("dob", dob, threshold(est.alpha), detector(new_dob.detector)),
        REF.LoadMonitor("pi", pi, threshold(getattr(new_pi.threshold, "alpha", None)),
                        detector(new_pi.detector)),
    ]


def _recorded(spec, scenario: str) -> dict[str, np.ndarray]:
    models = build_numeric_models(spec)
    scen = build_scenario(spec, next(s for s in spec.simulation.scenarios if s.name == scenario))
    rec = SampleRecorder(spec.n_joints, scen.signals()["t"].size)
    run_closed_loop(models.plant, build_controller(spec, "pid", models.terms), [rec], scen)
    return rec.data


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_spec_monitors_match_the_reference_on_closed_loop_and_random_samples(cli_runs, example):
    spec = load_spec(example=example)
    syn, _, out, _ = cli_runs[example]
    assert syn == 0
    gains = load_gains(out / "gains.json")
    lg = gains["observer"]["load_gain"]
    streams = {"paper-overloads": _recorded(spec, "paper-overloads")}
    thr = spec.detector.threshold
    limits = thr.tau_Lmax_Nm if isinstance(thr, ConstantThresholdSpec) else thr.base_Nm
    streams["random"] = eq.random_stream(spec.n_joints, 5000, 21, list(limits), F_CL=lg["F_CL"],
                                         F_SCL=lg["F_SCL"], qs=lg["qs_rad_s"])
    seen = dict.fromkeys(["alarm_samples", "collision_samples", "unobservable_samples",
                          "cell_changes", "out_of_range_samples"], 0)
    for data in streams.values():
        new, ref = _reference_monitors(spec, gains)
        for m_new, m_ref in zip(new, ref, strict=True):
            dev = eq.compare(m_new, m_ref, data)
            names = ["estimate", "limits", "gain"]
            names += ["disturbance", "v_hat", "q_hat"] if m_new.name == "pi" else []
            names += ["bias"] if "bias" in dev else []
            for name in names:
                assert dev[name] <= eq.RELATIVE_TOLERANCE, (example, m_new.name, name, dev)
            for key in seen:
                seen[key] += dev.get(key, 0)
    # The runs exercise what is compared.
    assert all(v > 0 for v in seen.values()), seen
