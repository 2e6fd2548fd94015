"""Controller samples recorded from a closed-loop run, to replay through other monitors.

:class:`SampleRecorder` runs in the loop like a monitor and keeps every
:class:`observers.ControllerSample` it is given; :meth:`SampleRecorder.load`
writes a recorded sample back into a sample's buffers, so a monitor can be
stepped (and timed, or compared with another) on exactly the samples the
loop produced.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from observers.core import SAMPLE_FIELDS, SampleFault

__all__ = ["SAMPLE_FIELDS", "SampleRecorder"]


class SampleRecorder:
    """A stand-in monitor that keeps every controller sample of a run of ``N`` samples.

    It never alarms and rejects nothing; the attributes the closed loop logs
    (``estimator``, ``limits``, ``detector``, ``sample_fault``) are zeros.  ``data[field]`` holds one row per
    sample (``inertia``: an ``n x n`` matrix per sample).
    """

    def __init__(self, n: int, N: int, name: str = "record") -> None:
        self.name = name
        self.data = {f: np.zeros((N, n, n) if f == "inertia" else (N, n)) for f in SAMPLE_FIELDS}
        self.estimator = SimpleNamespace(estimate=np.zeros(n), observable=np.zeros(n, dtype=bool))
        self.limits = np.zeros(n)
        self.detector = SimpleNamespace(incident=0)
        self._alarm = np.zeros(n, dtype=bool)
        self.sample_fault = SampleFault.NONE
        self.k = 0

    def reset(self) -> None:
        """Start recording from the first sample again."""
        self.k = 0

    def step(self, sample: Any) -> np.ndarray:
        """Keep the sample; returns no alarm."""
        for f in SAMPLE_FIELDS:
            self.data[f][self.k] = getattr(sample, f)
        self.k += 1
        return self._alarm

    def load(self, k: int, sample: Any) -> None:
        """Write recorded sample ``k`` into ``sample``'s arrays (in place)."""
        for f in SAMPLE_FIELDS:
            getattr(sample, f)[...] = self.data[f][k]
