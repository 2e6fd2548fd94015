"""A gains file is verified on load, not trusted (numpy only).

Each tampering the runtime used to accept is refused with an
:class:`~observers.ArtifactError` that names the field; the property test
mutates a gains file a thousand ways and finds no other exception and no
accepted file with an unstable or missing cell -- judged by a second route
(powers of every cell's error transition, and a count of the partition's
cells written out by hand).
"""

from __future__ import annotations

import copy
import itertools
import json
import math

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

import observers.gains
from observers import (
    ArtifactError,
    ControllerSample,
    PIObserver,
    load_gains,
    monitors_from_gains,
    verify_gains,
)


def _gains(n: int = 2, **kw):
    kw.setdefault("config_breakpoints", [-math.pi, 0.0, math.pi])
    kw.setdefault("speed_breakpoints", [0.05, 0.5, 1.5])
    return eq.synthetic_gains(n, seed=kw.pop("seed", 4), **kw)


def test_a_synthesised_file_passes_and_its_claims_are_reproduced():
    gains = _gains()
    table = verify_gains(gains)
    assert len(table.cells) == len(gains["cells"])
    assert len(table.uncertified) == len(gains["uncertified"]) > 0
    for cell, rec in zip(table.cells, gains["cells"], strict=True):
        assert cell.spectral_radius == pytest.approx(rec["margins"]["spectral_radius"], abs=1e-12)
        assert not cell.step_matrix.flags.writeable


def test_a_baseline_gain_that_failed_its_checks_runs_uncertified():
    """The Kalman table may hold a gain that failed the turning check (marked
    ``failed_verification``, its contraction claim reproduced): the runtime
    runs it and says so (``certified`` false); the same gain marked verified
    is refused (below), and in the PI observer's table no such status is read."""
    gains = _gains()
    _kalman_verified_but_not_contracting(gains)
    gains["kalman"]["cells"][0]["status"] = "failed_verification"
    table = verify_gains(gains)
    assert [c.certified for c in table.kalman_cells] == [
        c["status"] == "verified" for c in gains["kalman"]["cells"]]
    assert not table.kalman_cells[0].certified and all(c.certified for c in table.cells)
    kalman = monitors_from_gains(gains)[3]
    rec = gains["kalman"]["cells"][0]
    n = gains["n_joints"]
    s = ControllerSample(n)
    s.inertia[...] = np.eye(n)
    for j, sp in zip([j - 1 for j in rec["observable"]], rec["speed"], strict=True):
        bp = gains["partition"]["speed"][j]["breakpoints_rad_s"]
        s.qdot[j] = sp["sign"] * 0.5 * (bp[sp["index"]] + bp[sp["index"] + 1])
    for a, i in enumerate(rec["config_index"]):
        bp = gains["partition"]["configuration"][a]["breakpoints_rad"]
        s.q[a + 1] = 0.5 * (bp[i] + bp[i + 1])
    for _ in range(40):  # through the band's exit dwell
        kalman.step(s)
    est = kalman.estimator
    assert est.cell == rec["index"] and est.has_gain and not est.gain_certified
    assert not est.certified


def _scale_step(g):
    g["cells"][3]["step_matrix"] = (np.array(g["cells"][3]["step_matrix"]) * 1.5).tolist()


def _scale_step_and_claim(g):
    _scale_step(g)
    cell = g["cells"][3]
    n = g["n_joints"]
    G = np.array(cell["step_matrix"])
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    cell["margins"]["spectral_radius"] = float(max(abs(np.linalg.eigvals(G[:, : 3 * n] - G[:, 4 * n :] @ C))))


def _set(path, value):
    def mutate(g):
        obj = g
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value
    return mutate


def _delete(path):
    def mutate(g):
        obj = g
        for key in path[:-1]:
            obj = obj[key]
        del obj[path[-1]]
    return mutate


def _kalman_verified_but_not_contracting(g):
    """A Kalman cell whose turning check fails (rate bound raised, claim updated) marked verified."""
    cell = g["kalman"]["cells"][0]
    cell["rate_bound_1_s"] = 1e4
    n = g["n_joints"]
    G = np.array(cell["step_matrix"])
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    Phi = G[:, : 3 * n] - G[:, 4 * n :] @ C
    radius = float(max(abs(np.linalg.eigvals(Phi))))
    cell["margins"]["contraction_with_rate"] = observers.gains.contraction_with_rate(
        Phi, radius, cell["time_scale_rad_s"], 1e4, g["sample_time_s"], n)
    assert cell["margins"]["contraction_with_rate"] > 1.0
    cell["status"] = "verified"


TAMPERED = {
    # (mutation, words the message must contain)
    "step matrix x1.5, claim kept": (_scale_step, "cells[3]"),
    "step matrix x1.5, claim updated": (_scale_step_and_claim, "cells[3]"),
    "cell removed": (lambda g: g["cells"].pop(5), "removed"),
    "cell duplicated": (lambda g: g["cells"].append(copy.deepcopy(g["cells"][2])), "already given"),
    "uncertified cell dropped": (lambda g: g["uncertified"].pop(0), "removed"),
    "gain 1e300": (_set(["cells", 0, "step_matrix", 0, 0], 1e300), "step_matrix[0][0]"),
    "gain NaN": (_set(["cells", 0, "step_matrix", 1, 1], math.nan), "step_matrix[1][1]"),
    "negative threshold": (_set(["detector", "threshold", "tau_Lmax_Nm", 0], -5.0), "tau_Lmax_Nm[0]"),
    "persistence -3": (_set(["detector", "persistence_samples"], -3), "persistence_samples"),
    "release ratio 5": (_set(["detector", "release_ratio"], 5), "release_ratio"),
    "decreasing breakpoints": (_set(["partition", "speed", 0, "breakpoints_rad_s"], [0.05, 1.5, 0.5]),
                               "breakpoints_rad_s[2]"),
    "NaN breakpoint": (_set(["partition", "speed", 1, "breakpoints_rad_s", 1], math.nan),
                       "breakpoints_rad_s[1]"),
    "hysteresis 100": (_set(["partition", "hysteresis"], 100), "hysteresis"),
    "ragged step matrix": (lambda g: g["cells"][1]["step_matrix"][2].pop(), "step_matrix[2]"),
    "string step matrix": (_set(["cells", 1, "step_matrix"], "eye"), "step_matrix"),
    "string gain": (_set(["cells", 1, "step_matrix", 0, 3], "1.0"), "step_matrix[0][3]"),
    "cell not an object": (_set(["cells", 2], [1, 2, 3]), "cells[2]"),
    "missing observable": (_delete(["cells", 2, "observable"]), "observable"),
    "config_index 100": (_set(["cells", 2, "config_index"], [100]), "config_index[0]"),
    "float config_index": (_set(["cells", 2, "config_index"], [0.0]), "config_index[0]"),
    "joints out of order": (lambda g: next(c for c in reversed(g["cells"])
                                           if len(c["observable"]) > 1)["observable"].reverse(),
                            "observable"),
    "missing detector": (_delete(["detector"]), "detector"),
    "missing spec_sha256": (_delete(["spec_sha256"]), "spec_sha256"),
    "missing uncertified": (_delete(["uncertified"]), "uncertified"),
    "status failed": (_set(["cells", 0, "status"], "failed_verification"), "status"),
    "bool as a count": (_set(["detector", "collision_window_samples"], True),
                        "collision_window_samples"),
    "5000 breakpoints": (_set(["partition", "speed", 0, "breakpoints_rad_s"],
                              [0.05 + 1e-3 * k for k in range(5000)]), "breakpoints"),
    "old schema": (_set(["schema_version"], 1), "schema_version"),
    "schema 3 (no Kalman table)": (_set(["schema_version"], 3), "schema_version"),
    "missing Kalman table": (_delete(["kalman"]), "kalman"),
    "Kalman cell removed": (lambda g: g["kalman"]["cells"].pop(4), "kalman.cells + uncertified"),
    "Kalman status infeasible": (_set(["kalman", "cells", 1, "status"], "infeasible"),
                                 "kalman.cells[1].status"),
    "Kalman gain x1.5": (lambda g: g["kalman"]["cells"].__setitem__(2, {
        **g["kalman"]["cells"][2], "step_matrix": (1.5 * np.array(
            g["kalman"]["cells"][2]["step_matrix"])).tolist()}), "kalman.cells[2]"),
    "Kalman verified with a contraction above 1": (_kalman_verified_but_not_contracting,
                                                   "kalman.cells[0].margins.contraction_with_rate"),
    "top level list": (lambda g: g.clear(), "schema_version"),
}


@pytest.mark.parametrize("case", sorted(TAMPERED))
def test_tampered_gains_files_are_refused_with_the_field_named(case):
    mutate, words = TAMPERED[case]
    gains = _gains()
    mutate(gains)
    with pytest.raises(ArtifactError, match=None) as info:
        PIObserver(gains)
    assert words in str(info.value), str(info.value)
    with pytest.raises(ArtifactError):
        monitors_from_gains(gains)


def _top_speed(g, joint: int) -> float:
    """The highest speed the runtime keeps joint ``joint``'s last interval for:
    its top breakpoint plus the lookup hysteresis times the interval's width."""
    bp = g["partition"]["speed"][joint]["breakpoints_rad_s"]
    return bp[-1] + g["partition"]["hysteresis"] * (bp[-1] - bp[-2])


def _stribeck_only(g, joint: int, qs: float) -> float:
    """Joint ``joint``'s load acting through its Stribeck excess alone (F_CL = 0,
    the Stribeck velocity ``qs``); returns |F_L| at :func:`_top_speed`,
    F_SCL exp(-v_top / qs) (eq 8)."""
    lg = g["observer"]["load_gain"]
    lg["F_CL"][joint], lg["qs_rad_s"][joint] = 0.0, qs
    return lg["F_SCL"][joint] * math.exp(-_top_speed(g, joint) / qs)


@pytest.mark.parametrize("table", ["cells", "kalman.cells"])
def test_a_gain_where_the_load_has_no_effect_on_the_motion_is_refused(table):
    """A cell whose joint's |F_L| at the highest speed the runtime keeps it
    for (its top speed widened by the lookup hysteresis) is at most
    MIN_LOAD_GAIN divides the estimate by almost nothing; the synthesis gives such a cell no
    gain, and the reader refuses a file that does, in either table.  Just
    above the floor the same file is read."""
    gains = _gains()
    top_speed = _top_speed(gains, 0)  # 1.5 rad/s and the hysteresis: 1.52
    assert top_speed == pytest.approx(1.52)
    # F_SCL exp(-1.52 / qs) = 2e-12, then 0.5e-12: just above and below 1e-12.
    F_SCL = gains["observer"]["load_gain"]["F_SCL"][0]
    above = _stribeck_only(gains, 0, top_speed / math.log(F_SCL / 2e-12))
    assert above == pytest.approx(2e-12, rel=1e-9)
    verify_gains(gains)
    below = _stribeck_only(gains, 0, top_speed / math.log(F_SCL / 0.5e-12))
    assert below == pytest.approx(0.5e-12, rel=1e-9) and below <= observers.gains.MIN_LOAD_GAIN
    if table == "kalman.cells":
        # The PI table's cells of joint 1's top interval become uncertified:
        # only the Kalman table still has a gain there.
        top = len(gains["partition"]["speed"][0]["breakpoints_rad_s"]) - 2
        kept = []
        for cell in gains["cells"]:
            if any(sp["joint"] == 1 and sp["index"] == top for sp in cell["speed"]):
                gains["uncertified"].append({k: cell[k] for k in (
                    "index", "observable", "config_index", "speed")} | {"status": "infeasible"})
            else:
                kept.append(cell)
        gains["cells"] = kept
    with pytest.raises(ArtifactError) as info:
        verify_gains(gains)
    message = str(info.value)
    assert message.startswith(f"gains file {table}[") and "joint 1's load acts on" in message
    assert f"{below:.3g}" in message, message


def test_a_partition_too_large_for_the_c_lookup_is_refused():
    gains = _gains(3, config_breakpoints=[-math.pi, 0.0, math.pi], speed_breakpoints=[0.05, 1.5])
    for axis in gains["partition"]["configuration"]:
        axis["breakpoints_rad"] = np.linspace(-math.pi, math.pi, 200).tolist()
    with pytest.raises(ArtifactError, match="lookup entries"):
        verify_gains(gains)


def test_file_level_damage_is_an_artifact_error(tmp_path):
    good = _gains()
    for name, text in {"truncated": json.dumps(good)[:-40], "nan": '{"schema_version": NaN}',
                       "binary": b"\xff\xfe\x00".decode("latin-1"), "deep": "[" * 100000,
                       "list": "[1, 2]", "empty": ""}.items():
        path = tmp_path / f"{name}.json"
        path.write_text(text, encoding="latin-1" if name == "binary" else "utf-8")
        with pytest.raises(ArtifactError):
            PIObserver(path)
    with pytest.raises(ArtifactError, match="readable"):
        load_gains(tmp_path / "missing.json")


def test_a_spec_hash_mismatch_shows_both_hashes_in_full():
    gains = _gains()
    other = "0" * 12 + "f" * 52
    with pytest.raises(ArtifactError) as info:
        PIObserver(gains, expected_spec_sha256=other)
    assert other in str(info.value) and gains["spec_sha256"] in str(info.value)


# ------------------------------------------------------------------ property test
def _paths(obj, prefix=()):
    """Every (container, key) of a JSON tree, leaves and containers alike."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield obj, k, prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield obj, i, prefix + (i,)
            yield from _paths(v, prefix + (i,))


_HOSTILE_VALUES = [None, True, "x", "", [], {}, [1, 2], -1, 0, 1, 2, 3, 1e300, -1e300, math.nan,
                   math.inf, 1e-300, 0.5, -0.5, 100, 10**30, [[1.0]]]


def _mutate(gains, rng):
    """One to three random edits anywhere in the file (replace, delete,
    duplicate, scale, perturb a number)."""
    for _ in range(int(rng.integers(1, 4))):
        sites = list(_paths(gains))
        if not sites:
            return
        parent, key, _ = sites[int(rng.integers(len(sites)))]
        value = parent[key]
        op = rng.choice(["replace", "delete", "duplicate", "scale", "perturb"])
        if op == "replace":
            parent[key] = copy.deepcopy(_HOSTILE_VALUES[int(rng.integers(len(_HOSTILE_VALUES)))])
        elif op == "delete":
            del parent[key]
        elif op == "duplicate" and isinstance(parent, list):
            parent.insert(int(key), copy.deepcopy(value))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            parent[key] = value * float(rng.choice([-1.0, 0.0, 1.5, 10.0, 1e-9])) if op == "scale" \
                else value + float(rng.normal(0.0, 1e-3 * (abs(value) + 1e-3)))
        elif _is_matrix(value):  # a step matrix: scale it whole
            parent[key] = (np.asarray(value, dtype=float) * float(rng.choice([0.9, 1.5, 3.0]))).tolist()


def _is_matrix(value):
    return (isinstance(value, list) and value and all(isinstance(v, list) for v in value)
            and len({len(v) for v in value}) == 1
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for v in value for x in v))


def _cell_count(gains):
    """The partition's cells, written out: every set of observable joints,
    configuration cell, and (sign, interval) of each observable joint."""
    n = gains["n_joints"]
    config = [len(a["breakpoints_rad"]) - 1 for a in gains["partition"]["configuration"]]
    speed = [len(a["breakpoints_rad_s"]) - 1 for a in gains["partition"]["speed"]]
    keys = set()
    for pattern in [*range(1, 1 << n), 0]:  # 0: every joint in the band
        obs = [j for j in range(n) if pattern >> j & 1]
        for c in itertools.product(*[range(m) for m in config]):
            for s in itertools.product(*[[(sg, i) for sg in (1, -1) for i in range(speed[j])]
                                         for j in obs]):
                keys.add((tuple(obs), c, s))
    return len(keys)


def _unstable_by_powers(G, n):
    """Second route to stability: ``||Phi^k||`` must shrink below 1e-3 within
    20,000 steps (squaring), whatever the eigenvalue solver says."""
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    Phi = G[:, : 3 * n] - G[:, 4 * n :] @ C
    M = Phi.copy()
    for _ in range(15):  # Phi^(2^15)
        M = M @ M
        if not np.all(np.isfinite(M)):
            return True
    return np.linalg.norm(M, 2) > 1e-3


def test_mutated_gains_files_are_refused_or_sound():
    """1000 mutated files: an ArtifactError or an accepted file, never
    another exception; an accepted file has every cell of its partition
    exactly once and every certified cell stable (checked independently)."""
    base = _gains(2, config_breakpoints=[-math.pi, math.pi], speed_breakpoints=[0.05, 1.5],
                  seed=9, drop_fraction=0.2)
    assert base["uncertified"] and base["cells"]
    rng = np.random.default_rng(123)
    refused = accepted = 0
    for case in range(1000):
        gains = copy.deepcopy(base)
        _mutate(gains, rng)
        try:
            table = verify_gains(gains)
        except ArtifactError:
            refused += 1
            continue
        accepted += 1
        n = table.n
        assert len(table.cells) + len(table.uncertified) == _cell_count(gains), case
        for cell in table.cells:
            assert not _unstable_by_powers(cell.step_matrix, n), (case, cell.index)
        PIObserver(table)
    # Both outcomes are exercised (most edits break something; edits of
    # descriptive fields, small perturbations and deletions of unread keys do not).
    assert refused > 500 and accepted > 50, (refused, accepted)
