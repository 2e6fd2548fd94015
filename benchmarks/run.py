"""Loadwatch benchmark suite: ``python benchmarks/run.py``.

Runs every benchmark group in its own process (so peak memory and worker
pools of one group do not leak into the next), prints one table -- figure,
median, min-max, target, ratio, pass/fail -- and writes
``benchmarks/results.json``.  Each comparison is made side by side in the
same process, interleaved where it can be, and reported as medians of
repeats and as ratios: the machine may be shared and noisy.

Groups
------
simulation
    The 15 s ``paper-2dof`` closed loop (plant, computed-torque PID,
    DOB and PI observer) compiled into one call, against the Python loop and
    against a tight-tolerance CasADi IDAS run of the same scenario.
campaign
    1000 runs of the paper scenario on the local process pool; the same
    campaign serially, compared record by record; peak memory.
synthesis
    Full ``paper-2dof`` synthesis and verification on 1 and 2 workers, and
    on a two-process Dask LocalCluster (with the ``[dask]`` extra); the
    cvxpy re-solve (and cvxpy's own ``Problem.solve``) against a direct
    Clarabel call on the same problem data;
    wall time against the number of cells (log-log slope, figure); the
    three-link example ``planar-3dof`` (9 states): its synthesis and its
    compiled closed loop.
runtime
    Step time of the DOB, the PI observer, the momentum observer and the Kalman filter from
    Python (numpy runtime and the compiled export through ctypes) and in a C
    loop, on samples recorded from a closed-loop run; a fixed numpy step (one
    matrix-vector product on preallocated buffers) timed with them gives the
    machine's speed in the run, and each numpy row its ratio to it.
robots
    URDF robots (``panda``, ``ur5``; needs the ``[robots]`` extra): the
    workspace design's wall time against the number of joints (planar 2, 3,
    4, 6 links, UR5, Panda; log-log slope), the Panda's compiled closed loop
    and its 7-joint PI step from Python and in a C loop; beside the latter,
    the same step cut to the estimator of eqs 8 and 11 (no sample checks, no
    detector, the same estimates bit for bit), interleaved with it.

logs
    Replay of a robot log (``paper-2dof``'s overload run, written by
    ``loadwatch simulate --log``): rows per second through the four monitors,
    compiled and numpy, side by side on the same rows; peak memory of a
    whole ``loadwatch replay`` of a 1-minute and a 1-hour log (the run
    tiled), each in its own process.
identification
    Friction identification on 50 seeded simulated experiments of
    ``paper-2dof`` (``loadwatch experiment`` + ``simulate --log``, the spec's
    noise): per joint and parameter, the share of seeds whose 95 % interval
    holds the true value (target 0.9), with the spread of the normalised
    errors; the fit's wall time.

Options: ``--only GROUP[,GROUP]``, ``--quick`` (fewer runs and repeats, for a
smoke test; the targets still apply), ``--out FILE``, ``--merge`` (replace
only the groups run in an existing results file; the others keep their
rows and their date, listed in ``group_date_utc``).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
GROUPS = ("simulation", "campaign", "synthesis", "runtime", "robots", "logs", "identification")


# ---------------------------------------------------------------- rows
def row(group: str, figure: str, unit: str, values: list[float] | float, *,
        target: float | tuple[float, float] | None = None, sense: str = "max",
        note: str = "") -> dict[str, Any]:
    """One table row; ``sense`` says whether the target is an upper bound
    (``max``), a lower bound (``min``) or a range (``range``)."""
    vals = [float(v) for v in (values if isinstance(values, list) else [values])]
    med = statistics.median(vals)
    ratio = None
    passed = None
    if target is not None:
        if sense == "range":
            lo, hi = target  # type: ignore[misc]
            passed = lo <= med <= hi
            ratio = med
        else:
            ratio = med / float(target)  # type: ignore[arg-type]
            passed = ratio <= 1.0 if sense == "max" else ratio >= 1.0
    return {"group": group, "figure": figure, "unit": unit, "median": med, "min": min(vals),
            "max": max(vals), "repeats": len(vals), "target": target, "sense": sense,
            "ratio": ratio, "passed": passed, "note": note}


def _limit_threads() -> None:
    # threadpoolctl pins the BLAS libraries loaded so far: load them first
    # (SciPy bundles its own OpenBLAS), so that serial baselines run on one
    # thread like the workers do.
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _paper_spec(mutate=None):
    from design.spec import load_spec, spec_from_mapping

    spec = load_spec(example="paper-2dof")
    if mutate is None:
        return spec
    mapping = spec.to_mapping()
    mutate(mapping)
    return spec_from_mapping(mapping)


def _gains(spec) -> dict[str, Any]:
    from design.synthesis.export import gains_record
    from design.synthesis.solve import synthesize

    result = synthesize(spec, workers=2)
    if not result.feasible:
        raise RuntimeError(f"{spec.name}: synthesis did not verify every cell")
    return json.loads(json.dumps(gains_record(result)))  # as the runtime loads it


def _scenario(spec, name: str = "paper-overloads"):
    from design.assembly.scenarios import build_scenario

    return build_scenario(spec, next(s for s in spec.simulation.scenarios if s.name == name))


# ---------------------------------------------------------------- simulation
def bench_simulation(quick: bool) -> list[dict[str, Any]]:
    """Compiled loop vs Python loop vs IDAS on the 15 s paper run (PID)."""
    from design.assembly.monitors import build_monitors
    from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models
    from design.model.reference import reference_closed_loop
    from sim.closed_loop import run_closed_loop

    g = "simulation"
    spec = _paper_spec()
    gains = _gains(spec)
    models = build_numeric_models(spec)
    loop = build_compiled_loop(spec, gains)
    if loop is None:
        raise RuntimeError("no C compiler: the compiled loop is not available")
    ctrl = build_controller(spec, "pid", models.terms)
    scen = _scenario(spec)
    duration = spec.simulation.duration_s
    triple = (ctrl.kp, ctrl.kd, ctrl.ki)
    compiled, python = [], []
    for r in range(5 if quick else 9):
        t0 = time.perf_counter()
        fast = loop.run(scen, triple)
        compiled.append(time.perf_counter() - t0)
        if r < (1 if quick else 3):
            t0 = time.perf_counter()
            slow = run_closed_loop(models.plant, ctrl, build_monitors(spec, gains), scen)
            python.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    ref = reference_closed_loop(spec, scen, "pid", tolerance=1e-10, integrator="idas")
    idas_wall = time.perf_counter() - t0
    dq = float(np.abs(fast.q - ref.q).max())
    dtau = float(np.abs(fast.tau_F - ref.tau_F).max())
    same = float(np.abs(fast.q - slow.q).max())
    rt_c = [duration / w for w in compiled]
    rt_p = [duration / w for w in python]
    return [
        row(g, "closed loop, compiled (plant+PID+DOB+PI), real-time factor", "x", rt_c, target=200,
            sense="min", note=f"{duration:g} s paper-overloads run, one core; wall {statistics.median(compiled) * 1e3:.1f} ms"),
        row(g, "closed loop, Python loop (same models), real-time factor", "x", rt_p,
            note=f"compiled / Python speed-up {statistics.median(rt_c) / statistics.median(rt_p):.0f}x; "
                 f"max |q_compiled - q_python| {same:.1e} rad"),
        row(g, "max |q - q_IDAS| over the run", "rad", dq, target=5e-5,
            note=f"IDAS reltol=abstol=1e-10 per sample, {idas_wall:.1f} s wall "
                 f"({duration / idas_wall:.1f}x real time)"),
        row(g, "max |tau_F - tau_F,IDAS| over the run", "Nm", dtau, target=0.1),
    ]


# ---------------------------------------------------------------- campaign
def _strip_times(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k != "wall_time_s"}


def bench_campaign(quick: bool) -> list[dict[str, Any]]:
    """1000 runs on 2 workers; the same serially; records compared."""
    from design.validation.campaign import RUNS_FILE, run_campaign

    g = "campaign"
    runs = 100 if quick else 1000

    def more(m):
        m["campaign"]["runs"] = runs

    spec = _paper_spec(more)
    gains = _gains(spec)
    with tempfile.TemporaryDirectory(prefix="lw-bench-") as tmp:
        par, ser = Path(tmp) / "parallel", Path(tmp) / "serial"
        t0 = time.perf_counter()
        run_campaign(spec, par, gains=gains, workers=2)
        wall_par = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_campaign(spec, ser, gains=gains, workers=1)
        wall_ser = time.perf_counter() - t0

        def records(d: Path) -> list[dict[str, Any]]:
            lines = (d / RUNS_FILE).read_text().splitlines()[1:]
            return sorted((_strip_times(json.loads(x)) for x in lines), key=lambda r: r["index"])

        a, b = records(par), records(ser)
        identical = a == b and len(a) == runs
        agg_a = json.loads((par / "campaign.json").read_text())
        agg_b = json.loads((ser / "campaign.json").read_text())
        agg_a.pop("footer", None)
        agg_b.pop("footer", None)
        identical = identical and agg_a == agg_b
    peak_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    target = 120.0 * runs / 1000
    return [
        row(g, f"{runs} runs x 15 s, 2 workers, wall time", "s", wall_par, target=target,
            note=f"{runs * 15 / wall_par:.0f} simulated s per s"),
        row(g, f"{runs} runs serially (1 process), wall time", "s", wall_ser,
            note=f"parallel speed-up {wall_ser / wall_par:.2f}x on 2 workers"),
        row(g, "parallel records identical to the serial run", "bool", float(identical), target=1.0,
            sense="min", note="every run record (wall times excepted) and the aggregate"),
        row(g, "peak resident memory, main process", "MiB", peak_self),
        row(g, "peak resident memory, largest worker", "MiB", peak_children),
    ]


# ---------------------------------------------------------------- synthesis
def _direct_clarabel(prob, data) -> tuple[float, float]:
    """A direct Clarabel solve of the data the workbench sends it: (wall s, objective)."""
    import clarabel

    P, q, A, b, cones, settings = prob.solver_data(data)
    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(P, q, A, b, cones, settings)
    sol = solver.solve()
    wall = time.perf_counter() - t0
    return wall, float(sol.obj_val)


def _spin(n: int) -> int:
    total = 0
    for i in range(n):
        total += i * i
    return total


def _machine_speedup(items: int = 8, n: int = 1_500_000) -> float:
    """Wall of ``items`` CPU-bound tasks in this process over that on a warm 2-process pool."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_spin, [1000, 1000]))
        t0 = time.perf_counter()
        list(pool.map(_spin, [n] * items))
        parallel = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(items):
        _spin(n)
    serial = time.perf_counter() - t0
    return serial / parallel


def _dask_synthesis_rows(spec, local, local_walls: list[float], quick: bool) -> list[dict[str, Any]]:
    """The same synthesis on a two-process Dask LocalCluster, against the local pool's walls."""
    try:
        import distributed
    except ImportError:
        return []
    from design.synthesis.export import gains_record
    from design.synthesis.solve import synthesize

    def cells(result):
        return [{k: v for k, v in c.items() if k != "solver"} for c in gains_record(result)["cells"]]

    walls = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        synthesize(spec, dask_scheduler=cluster.scheduler_address)  # workers build their models
        for _ in range(2 if quick else 5):
            t0 = time.perf_counter()
            remote = synthesize(spec, dask_scheduler=cluster.scheduler_address)
            walls.append(time.perf_counter() - t0)
    same = cells(remote) == cells(local)
    return [row("synthesis", "same, Dask LocalCluster (2 worker processes, 1 thread each)", "s", walls,
                note=f"{statistics.median(walls) / statistics.median(local_walls):.2f}x the local pool's "
                     f"wall; gains and certificates {'identical' if same else 'DIFFERENT'} to the local run")]


def bench_synthesis(quick: bool) -> list[dict[str, Any]]:
    """Wall times on 1 and 2 workers, cvxpy overhead, scaling with the cells."""
    from design.synthesis.lmi import problem_for
    from design.synthesis.solve import synthesize

    g = "synthesis"
    spec = _paper_spec()
    w1, w2, ceiling = [], [], []
    result = None
    # Warm-up: compiled LMI structures and mapped model functions, which
    # workers forked later inherit; then every repeat measures the same state.
    synthesize(spec, workers=1)
    for _ in range(2 if quick else 5):
        t0 = time.perf_counter()
        result = synthesize(spec, workers=2)
        w2.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        synthesize(spec, workers=1)
        w1.append(time.perf_counter() - t0)
        ceiling.append(_machine_speedup())
    assert result is not None and result.feasible
    dask_rows = _dask_synthesis_rows(spec, result, w2, quick)
    n_cells = len(result.cells)
    speedups = [a / b for a, b in zip(w1, w2, strict=True)]
    solves = [d.solution.wall_time_s for d in result.cells
              if d.solution is not None and d.shared_with is None]
    per_cell = [w / n_cells for w in w2]

    # The workbench's re-solve (cvxpy's compiled parameter map into Clarabel)
    # and cvxpy's own Problem.solve, each against a direct Clarabel call on the
    # same data, interleaved, per distinct problem.
    import cvxpy as cp

    formulation = spec.lmi.formulation
    from design.synthesis.lmi import minimum_variance_gain

    ratios, own_ratios, gaps, steps_ms, step_shares = [], [], [], [], []
    distinct = [d for d in result.cells if d.lmi is not None and d.shared_with is None]
    for d in distinct[: 12 if quick else len(distinct)]:
        prob = problem_for(d.lmi, formulation)
        sol = prob.solve(d.lmi)  # compiled, caches warm
        via_map, via_solve, direct, step = [], [], [], []
        for _ in range(3 if quick else 5):
            t0 = time.perf_counter()
            prob._solve_via_data(d.lmi)  # the map and Clarabel, without the gain step
            via_map.append(time.perf_counter() - t0)
            if formulation == "mean_square":
                t0 = time.perf_counter()
                minimum_variance_gain(d.lmi, sol)
                step.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            prob.set_parameters(d.lmi)
            prob.problem.solve(solver=cp.CLARABEL)
            via_solve.append(time.perf_counter() - t0)
            wall, obj = _direct_clarabel(prob, d.lmi)
            direct.append(wall)
        ratios.append(statistics.median(via_map) / statistics.median(direct))
        own_ratios.append(statistics.median(via_solve) / statistics.median(direct))
        if step:
            steps_ms.append(statistics.median(step) * 1e3)
            step_shares.append(statistics.median(step) / statistics.median(via_map))
        value = sol.objective if formulation == "hinf" else sol.objective**2  # gamma or trace W
        # Second route: cvxpy's own solve of the same parametrised problem (the
        # mean-square problem's value is its scaled objective with the tie-break).
        other = prob.problem.value if formulation == "hinf" else float(np.trace(prob.W.value))
        gaps.append(abs(value - other) / max(1e-12, abs(other)))

    # Wall time against the number of cells: finer configuration partitions.
    counts = [4, 8, 16] if quick else [4, 8, 16, 32, 64]
    sizes, walls = [], []
    for count in counts:
        def finer(m, count=count):
            m["scheduling"]["configuration"][0]["breakpoints_rad"] = list(
                np.linspace(-math.pi, math.pi, count + 1))
        s = _paper_spec(finer)
        t0 = time.perf_counter()
        res = synthesize(s, workers=2)
        walls.append(time.perf_counter() - t0)
        sizes.append(len(res.cells))
        if not res.feasible:
            raise RuntimeError(f"{count} configuration cells: not every cell verified")
    slope = float(np.polyfit(np.log(sizes), np.log(walls), 1)[0])
    _scaling_figure(sizes, walls, slope)
    return [
        row(g, f"paper-2dof synthesis + verification, 2 workers ({n_cells} cells)", "s", w2, target=5.0,
            note=f"{result.unique_problems} distinct problems; {statistics.median(per_cell) * 1e3:.1f} ms "
                 f"per cell; median solve {statistics.median(solves) * 1e3:.1f} ms per problem"),
        row(g, "same, 1 worker", "s", w1),
        *dask_rows,
        row(g, "parallel speed-up, 2 workers vs 1", "x", speedups, target=1.8, sense="min",
            note=f"parallel efficiency {statistics.median(speedups) / statistics.median(ceiling):.0%} "
                 "of the machine reference below"),
        row(g, "machine reference: CPU-bound pure-Python task, 2 processes vs 1", "x", ceiling,
            note="what two processes on this machine give work with no sharing at all, measured "
                 "between the synthesis repeats"),
        row(g, "cvxpy re-solve (compiled parameter map, gain step apart) / direct Clarabel call, per problem",
            "ratio", ratios, target=1.1,
            note=f"{len(ratios)} problems, medians of repeats, interleaved; the workbench's path "
                 "(cp.Parameter problem built once, parameters applied through cvxpy's compiled "
                 "map, primal read back; the least-residual gain step, timed in its own row, "
                 "comes on top); objectives agree with cvxpy's own Problem.solve to "
                 f"{max(gaps):.1e} (relative)"),
        row(g, "cvxpy Problem.solve (same problem) / direct Clarabel call, per problem", "ratio",
            own_ratios, note="for comparison: cvxpy's solve also validates the parameters and "
                             "recovers the duals of every LMI"),
        *([row(g, "least-residual gain step after each mean-square solve, per problem", "ms", steps_ms,
               note=f"lmi.minimum_variance_gain: {statistics.median(step_shares):.1%} of the re-solve "
                    "(median); the bisection over every LMI's largest eigenvalue")] if steps_ms else []),
        row(g, f"wall time vs cells, log-log slope ({sizes[0]}..{sizes[-1]} cells)", "-", slope,
            target=(0.8, 1.2), sense="range",
            note="walls " + ", ".join(f"{n}: {w:.1f} s" for n, w in zip(sizes, walls, strict=True))
                 + "; figure benchmarks/synthesis_scaling.png"),
        *_three_link_rows(quick),
    ]


def _timed_compiled_loop(spec, gains: dict[str, Any], controller: str, scenario: str,
                         repeats: int) -> tuple[list[float], Any]:
    """Wall times (s) of ``repeats`` compiled closed-loop runs of one scenario, and the last run."""
    from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models

    gains = json.loads(json.dumps(gains))  # as the runtime loads it
    loop = build_compiled_loop(spec, gains)
    if loop is None:
        raise RuntimeError("no C compiler: the compiled loop is not available")
    ctrl = build_controller(spec, controller, build_numeric_models(spec).terms)
    scen = _scenario(spec, scenario)
    walls, run = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = loop.run(scen, (ctrl.kp, ctrl.kd, ctrl.ki if controller == "pid" else None))
        walls.append(time.perf_counter() - t0)
    return walls, run


def _three_link_rows(quick: bool) -> list[dict[str, Any]]:
    """The second example: planar-3dof (9 observer states), synthesis and its compiled loop."""
    from design.spec import load_spec
    from design.synthesis.export import gains_record
    from design.synthesis.solve import synthesize

    spec = load_spec(example="planar-3dof")
    walls = []
    result = None
    for _ in range(1 if quick else 2):
        t0 = time.perf_counter()
        result = synthesize(spec, workers=2)
        walls.append(time.perf_counter() - t0)
    assert result is not None
    if not result.feasible:
        raise RuntimeError("planar-3dof: synthesis did not verify every cell")
    cells = len(result.cells)
    solves = [d.solution.wall_time_s for d in result.cells
              if d.solution is not None and d.shared_with is None]
    vertices = max(len(d.polytope.output_map) for d in result.cells)
    compiled, _ = _timed_compiled_loop(spec, gains_record(result), "pid", "overloads",
                                       3 if quick else 7)
    duration = spec.simulation.duration_s
    return [
        row("synthesis", f"planar-3dof synthesis + verification, 2 workers ({cells} cells)", "s", walls,
            note=f"3-link arm, 9-state observer; {result.unique_problems} distinct problems; "
                 f"{statistics.median(walls) / cells * 1e3:.1f} ms per cell; median solve "
                 f"{statistics.median(solves) * 1e3:.1f} ms per problem (up to {vertices} output "
                 f"vertices, noise input by its norm bound); all cells verified"),
        row("simulation", "planar-3dof closed loop, compiled, real-time factor", "x",
            [duration / w for w in compiled], target=200, sense="min",
            note=f"{duration:g} s overloads run (PID, DOB + PI), one core; "
                 f"wall {statistics.median(compiled) * 1e3:.1f} ms"),
    ]


def _scaling_figure(sizes: list[int], walls: list[float], slope: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    ax.loglog(sizes, walls, "o-", label=f"measured (slope {slope:.2f})")
    ref = np.array([sizes[0], sizes[-1]], dtype=float)
    ax.loglog(ref, walls[0] * ref / ref[0], "--", color="0.5", label="slope 1")
    ax.set_xlabel("cells")
    ax.set_ylabel("wall time on 2 workers (s)")
    ax.set_title("paper-2dof synthesis + verification")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(HERE / "synthesis_scaling.png")
    plt.close(fig)


# ---------------------------------------------------------------- runtime
def _python_step_times(monitor, rec, sample) -> tuple[float, np.ndarray]:
    """Mean step time (s) over the recorded samples, the sample updated in place (untimed)."""
    N = rec.k
    monitor.reset()
    est = np.zeros(N)
    clock = time.perf_counter_ns
    total = 0
    for k in range(N):
        rec.load(k, sample)
        t0 = clock()
        monitor.step(sample)
        total += clock() - t0
        est[k] = monitor.estimator.estimate[0]
    return total * 1e-9 / N, est


class _FixedNumpyStep:
    """A fixed numpy step, timed with the monitors for the machine's speed in the run.

    Five slice copies from the sample into a preallocated buffer and one
    product with the PI observer's first ``[A_d, B_d, L_d]`` (``3n x 6n``):
    what a step written as one matrix-vector product costs.  Its ratio to a
    monitor's step does not depend on how busy the shared machine is.
    """

    def __init__(self, step_matrix: list[list[float]], n: int) -> None:
        self.G = np.array(step_matrix)
        self.n = n
        self.z = np.zeros(6 * n)
        self.estimate = np.zeros(3 * n)
        self.estimator = self

    def reset(self) -> None:
        self.z[:] = 0.0

    def step(self, sample) -> np.ndarray:
        n, z = self.n, self.z
        z[:n] = sample.q
        z[n : 2 * n] = sample.qdot
        z[3 * n : 4 * n] = sample.u
        z[4 * n : 5 * n] = sample.q
        z[5 * n :] = sample.qdot
        return self.G.dot(z, out=self.estimate)


def bench_runtime(quick: bool) -> list[dict[str, Any]]:
    """Observer steps from Python and in a C loop on a recorded 15 s run."""
    from design.assembly.monitors import build_monitors
    from design.assembly.plant import build_controller, build_numeric_models
    from design.codegen.c_export import observer_sources
    from design.model.native import compile_library
    from observers import ControllerSample
    from observers.native import NativeMonitor
    from sim.closed_loop import run_closed_loop
    from sim.recording import SAMPLE_FIELDS, SampleRecorder

    g = "runtime"
    spec = _paper_spec()
    n = spec.n_joints
    gains = _gains(spec)
    models = build_numeric_models(spec)
    scen = _scenario(spec)
    N = scen.signals()["t"].size
    rec = SampleRecorder(n, N)
    run_closed_loop(models.plant, build_controller(spec, "pid", models.terms), [rec], scen)
    data = rec.data
    sources = observer_sources(gains)
    lib = compile_library(sources, "lw_observer")
    repeats = 3 if quick else 7
    clock = time.perf_counter_ns
    overhead = statistics.median([-(clock() - clock()) for _ in range(10001)]) * 1e-9
    rows = []
    kinds = ("dob", "pi", "momentum", "kalman")
    numpy_monitors = dict(zip(kinds, build_monitors(spec, gains), strict=True))
    native = {k: NativeMonitor(str(lib), k, n) for k in kinds}
    # The PI monitor again with learned threshold scales (1.1 in every cell):
    # what the per-sample cell lookup and product cost, side by side.
    learned_gains = _with_learned_scales(gains, 1.1)
    learned_sources = observer_sources(learned_gains)
    learned_lib = compile_library(learned_sources, "lw_observer_learned")
    numpy_monitors["learned"] = build_monitors(spec, learned_gains)[1]
    native["learned"] = NativeMonitor(str(learned_lib), "pi", n)
    sample = ControllerSample(n)
    times: dict[str, list[float]] = {f"{w}-{k}": [] for w in ("numpy", "c") for k in (*kinds, "learned")}
    fixed = _FixedNumpyStep(gains["cells"][0]["step_matrix"], n)
    times["fixed"] = []
    estimates: dict[str, np.ndarray] = {}
    for _ in range(repeats):
        times["fixed"].append(_python_step_times(fixed, rec, sample)[0] * 1e6)
        for kind in (*kinds, "learned"):
            for key, mon in ((f"numpy-{kind}", numpy_monitors[kind]), (f"c-{kind}", native[kind])):
                t, est = _python_step_times(mon, rec, sample)
                times[key].append(t * 1e6)
                estimates[key] = est
    agree = {k: float(np.abs(estimates[f"c-{k}"] - estimates[f"numpy-{k}"]).max()) for k in kinds}
    labels = (("pi", "PI observer"), ("dob", "DOB"), ("momentum", "momentum observer"),
              ("kalman", "Kalman filter"))
    fixed_us = statistics.median(times["fixed"])
    rows.append(row(g, f"fixed numpy step from Python (5 copies, one {3 * n} x {6 * n} product)", "us",
                    times["fixed"], note="the machine's speed in this run, timed with the monitors"))
    for obs, label in labels:
        numpy_us = statistics.median(times[f"numpy-{obs}"])
        rows.append(row(g, f"{label} step from Python, numpy runtime", "us", times[f"numpy-{obs}"],
                        target={"pi": 10.0, "dob": 5.0}.get(obs),
                        note=f"whole monitor: estimator, threshold, detector; "
                             f"{numpy_us / fixed_us:.2f}x the fixed numpy step"))
        rows.append(row(g, f"{label} step from Python, compiled export (ctypes)", "us",
                        times[f"c-{obs}"], target=3.0,
                        note=f"{statistics.median(times[f'numpy-{obs}']) / statistics.median(times[f'c-{obs}']):.1f}x "
                             f"faster than numpy; estimates agree to {agree[obs]:.1e} Nm; includes "
                             f"{overhead * 1e9:.0f} ns of timer"))

    learned_us = statistics.median(times["numpy-learned"])
    rows.append(row(g, "PI observer step from Python, numpy runtime, learned threshold scales", "us",
                    times["numpy-learned"],
                    note=f"{learned_us / statistics.median(times['numpy-pi']):.2f}x the step without "
                         "them, same run"))
    rows.append(row(g, "PI observer step from Python, compiled export (ctypes), learned threshold "
                    "scales", "us", times["c-learned"],
                    note=f"{statistics.median(times['c-learned']) / statistics.median(times['c-pi']):.2f}x "
                         "the step without them, same run"))

    # The C loop: observer.c with the step driver, same flags as the export.
    driver = (HERE / "observer_step.c").read_text()
    arrays = [np.ascontiguousarray(data[f]) for f in SAMPLE_FIELDS]
    reps = 11 if quick else 41
    ptr = ctypes.POINTER(ctypes.c_double)
    c_loop: dict[str, np.ndarray] = {}
    for variant, variant_sources in (("", sources), ("-learned", learned_sources)):
        bench_lib = ctypes.CDLL(str(compile_library({**variant_sources, "observer_step.c": driver},
                                                    f"lw_bench_step{variant.replace('-', '_')}")))
        fn = bench_lib.lw_bench_steps
        fn.restype = ctypes.c_int
        for kind, obs in ((1, "pi"), (0, "dob"), (2, "momentum"), (3, "kalman")):
            if variant and obs != "pi":
                continue
            ns = np.zeros(reps)
            checksum = np.zeros(reps)
            fn(ctypes.c_int(kind), ctypes.c_long(N), ctypes.c_int(reps),
               *[a.ctypes.data_as(ptr) for a in arrays], ns.ctypes.data_as(ptr),
               checksum.ctypes.data_as(ptr))
            c_loop[obs + variant] = ns
            ref_sum = float(estimates[f"numpy-{'learned' if variant else obs}"].sum())
            c_loop[f"{obs}{variant}-checksum"] = np.array([abs(checksum[0] - ref_sum)
                                                          / max(1.0, abs(ref_sum))])
    for obs, label in labels:
        rows.append(row(g, f"{label} step in a C loop", "ns", list(c_loop[obs]), target=50.0,
                        note=f"{N} recorded samples per repeat; checksum vs numpy "
                             f"{c_loop[obs + '-checksum'][0]:.1e} (relative)"))
    rows.append(row(g, "PI observer step in a C loop, learned threshold scales", "ns",
                    list(c_loop["pi-learned"]),
                    note=f"{np.median(c_loop['pi-learned']) / np.median(c_loop['pi']):.2f}x the step "
                         f"without them, same run; checksum vs numpy "
                         f"{c_loop['pi-learned-checksum'][0]:.1e} (relative)"))
    return rows


def _with_learned_scales(gains: dict[str, Any], scale: float) -> dict[str, Any]:
    """``gains`` with one learned threshold scale in every cell of every monitor."""
    from observers import ThresholdCells, verify_gains

    table = verify_gains(gains)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    rows = [[scale] * cells.count(j) for j in range(table.n)]
    return {**gains, "learned_thresholds": {
        "training": {"runs": 20, "seed": 0, "false_alarm_target": 0.01, "confidence": 0.9},
        "scales": {name: rows for name in ("dob", "pi", "momentum", "kalman")}}}


# ---------------------------------------------------------------- robots
def _planar_workspace_spec(links: int):
    """planar-3dof widened to ``links`` links (the third link repeated), designed over its
    workspace up to 0.5 rad/s per joint."""
    from design.spec import load_spec, spec_from_mapping

    m = load_spec(example="planar-3dof").to_mapping()

    def widen(values: list) -> list:
        return [values[min(i, len(values) - 1)] for i in range(links)]

    m["robot"]["links"] = widen(m["robot"]["links"])
    m["friction"]["joints"] = widen(m["friction"]["joints"])
    for gains in m["controller"]["gains"].values():
        if gains is not None:
            for key in gains:
                gains[key] = widen(gains[key])
    m["observers"]["dob"]["kd_rad_s"] = widen(m["observers"]["dob"]["kd_rad_s"])
    for key in ("enter_rad_s", "exit_rad_s"):
        m["observers"]["band"][key] = widen(m["observers"]["band"][key])
    thr = m["detector"]["threshold"]
    for key in ("tau_Lmax_Nm", "base_Nm"):
        if key in thr:
            thr[key] = widen(thr[key])
    for key in ("nominal_Nm", "noise_std_Nm"):
        m["simulation"]["loads"][key] = widen(m["simulation"]["loads"][key])
    m["simulation"]["trajectory"]["joints"] = widen(m["simulation"]["trajectory"]["joints"])
    m["simulation"]["scenarios"] = [{"name": "healthy", "description": "no fault", "faults": []}]
    m.pop("campaign", None)
    sch = m["scheduling"]
    sch["structure"] = "workspace"
    sch["configuration"] = []
    # 0.5 rad/s: at 1.5 rad/s the six-link chain's coordinates
    # turn at up to 111 1/s, more than the pole region admits (infeasible, diagnosed), and
    # at 0.6 rad/s one sample of that turning does not contract (failed verification).
    top = 0.5
    sch["uncertified_trajectory"] = "warning"  # the references reach 1 rad/s; only design time counts
    sch["speed"] = [{"joint": j + 1, "breakpoints_rad_s": [m["observers"]["band"]["enter_rad_s"][j], top]}
                    for j in range(links)]
    sch["max_acceleration_rad_s2"] = widen(sch["max_acceleration_rad_s2"])
    m["name"] = f"planar-{links}link-workspace"
    return spec_from_mapping(m)


# The monitor's step less what the estimator does not need: the value and
# symmetry checks of a sample (issue 10's hardening) and the detector of eq 10.
# What remains is the estimator of eqs 8 and 11 -- the band, F_L's exp, H's
# LDL^T with its pivot checks, the solve, the gain product and H xi -- on the
# same samples.  Each edit must apply: a changed template fails here loudly.
_ESTIMATOR_ONLY_EDITS = (
    ("if (!(total <= 0.5 * LW_SAMPLE_LIMIT)) {", "if (0) {"),
    ("if (!symmetric) return LW_SAMPLE_INERTIA;", "(void)symmetric;"),
    ("fault = lw_detector_step(&m->detector, m->obs.estimate, m->threshold.value, "
     "m->obs.band.observable);", "fault = 0;"),
)


def _estimator_only(observer_c: str) -> str:
    """``observer.c`` with its PI step cut to the estimator (not a monitor: a measurement)."""
    for old, new in _ESTIMATOR_ONLY_EDITS:
        if old not in observer_c:
            raise RuntimeError(f"the estimator-only build no longer applies: {old!r} is not in observer.c")
        observer_c = observer_c.replace(old, new)
    return observer_c


def bench_robots(quick: bool) -> list[dict[str, Any]]:
    """URDF robots: workspace design time against n, the Panda's compiled loop and PI step."""
    from design.assembly.monitors import build_monitors
    from design.codegen.c_export import observer_sources
    from design.model.native import compile_library
    from design.spec import load_spec
    from design.synthesis.export import gains_record
    from design.synthesis.solve import synthesize
    from design.synthesis.workspace import build_workspace_data
    from observers import ControllerSample
    from observers.native import NativeMonitor
    from sim.recording import SAMPLE_FIELDS

    g = "robots"
    cases = [(f"planar {k}-link", lambda k=k: _planar_workspace_spec(k)) for k in (2, 3, 4, 6)]
    cases += [("UR5", lambda: load_spec(example="ur5")), ("Panda", lambda: load_spec(example="panda"))]
    rows, sizes, walls, results = [], [], [], {}
    for label, make in cases:
        spec = make()
        wall = []
        for _ in range(1 if quick else 3):
            t0 = time.perf_counter()
            result = synthesize(spec)
            wall.append(time.perf_counter() - t0)
        if not result.feasible:
            raise RuntimeError(f"{label}: the workspace design did not verify")
        d = result.cells[0]
        sizes.append(spec.n_joints)
        walls.append(statistics.median(wall))
        results[label] = (spec, result)
        rows.append(row(g, f"{label} workspace design + verification ({spec.n_joints} joints)", "s",
                        wall, target=60.0 if label == "Panda" else None,
                        note=f"1 LMI problem of {3 * spec.n_joints} states; turning-rate bound "
                             f"{d.polytope.rate_bound:.1f} 1/s (largest sampled "
                             f"{d.verification['turning_rate_sampled_max_1_s']:.1f}); verified"))
    slope = float(np.polyfit(np.log(sizes), np.log(walls), 1)[0])
    rows.append(row(g, "workspace design wall time vs joints, log-log slope", "-", slope,
                    note="joints " + ", ".join(f"{n}: {w:.1f} s" for n, w in zip(sizes, walls,
                                                                                  strict=True))
                         + " (polynomial: a slope, not an exponent per joint)"))

    spec, result = results["Panda"]
    n = spec.n_joints
    gains = json.loads(json.dumps(gains_record(result)))
    compiled, run = _timed_compiled_loop(spec, gains, "pd", "overload-each-joint", 3 if quick else 7)
    duration = spec.simulation.duration_s
    rows.append(row(g, "Panda closed loop, compiled (plant+PD+DOB+PI+momentum+Kalman), real-time factor", "x",
                    [duration / w for w in compiled], target=100, sense="min",
                    note=f"{duration:g} s overload-each-joint run, one core; wall "
                         f"{statistics.median(compiled) * 1e3:.0f} ms; 2 plant steps per sample, 2 "
                         "rigid-body evaluations each (no contact force acts: no contact Jacobians)"))

    # PI step on the run's own states: the samples a controller would hand over.
    assert run is not None
    steps = run.q.shape[0]
    sources = observer_sources(gains)
    lib = compile_library(sources, "lw_bench_panda")
    numpy_pi = build_monitors(spec, gains)[1]
    native = NativeMonitor(str(lib), "pi", n)
    sample = ControllerSample(n)
    ws = build_workspace_data(spec)
    H, _ = ws.inertia_and_turning(np.ascontiguousarray(run.q))
    rng = np.random.default_rng(0)
    U = rng.standard_normal((steps, n))
    clock = time.perf_counter_ns
    times = {"numpy": [], "c": []}
    for _ in range(3 if quick else 5):
        for key, mon in (("numpy", numpy_pi), ("c", native)):
            mon.reset()
            total = 0
            for k in range(0, steps, 4):
                sample.q = run.q[k]
                sample.qdot = run.qd[k]
                sample.u = U[k]
                sample.inertia = H[k]
                t0 = clock()
                mon.step(sample)
                total += clock() - t0
            times[key].append(total * 1e-3 / len(range(0, steps, 4)))
    rows.append(row(g, "Panda PI step from Python, compiled export (ctypes)", "us", times["c"],
                    target=3.0, note="whole monitor: estimator, threshold, detector; 7 joints"))
    rows.append(row(g, "Panda PI step from Python, numpy runtime", "us", times["numpy"],
                    note=f"{statistics.median(times['numpy']) / statistics.median(times['c']):.1f}x "
                         "the compiled step"))
    driver = (HERE / "observer_step.c").read_text()
    fields = {"q": run.q, "qdot": run.qd, "u": U, "inertia": H.reshape(steps, n * n)}
    arrays = [np.ascontiguousarray(fields.get(f, np.zeros((steps, n)))) for f in SAMPLE_FIELDS]
    reps = 11 if quick else 41
    ptr = ctypes.POINTER(ctypes.c_double)
    # The portable build (every library's flags) and the same code for this
    # machine's instruction set, interleaved repeat by repeat.
    # Beside them, the estimator alone (portable build): what of the step the
    # sample checks and the detector leave to the rest of the target.
    native_flags = ("-O3", "-march=native")
    builds = {(): sources, native_flags: sources,
              "estimator": {**sources, "observer.c": _estimator_only(sources["observer.c"])}}
    steppers = {}
    for key, build in builds.items():
        flags = () if key == "estimator" else key
        fn = ctypes.CDLL(str(compile_library({**build, "observer_step.c": driver},
                                             "lw_bench_panda_step", flags))).lw_bench_steps
        fn.restype = ctypes.c_int
        steppers[key] = fn
    pointers = [a.ctypes.data_as(ptr) for a in arrays]
    ns = {key: [] for key in steppers}
    checksums = {}
    for _ in range(reps):
        for key, fn in steppers.items():
            out, checksum = np.zeros(1), np.zeros(1)
            fn(ctypes.c_int(1), ctypes.c_long(steps), ctypes.c_int(1), *pointers,
               out.ctypes.data_as(ptr), checksum.ctypes.data_as(ptr))
            ns[key].append(float(out[0]))
            checksums[key] = float(checksum[0])
    ref_sum = checksums[()]
    rows.append(row(g, "Panda PI step in a C loop", "ns", ns[()], target=150.0,
                    note=f"{steps} samples of the run per repeat; 7 joints (sample checks, H^-1 by "
                         "LDL^T, one gain packed to its non-zero entries); -O2 -ffp-contract=off -std=c99"))
    rows.append(row(g, "Panda PI step in a C loop, -O3 -march=native", "ns", ns[native_flags],
                    note=f"the same code for this machine's instruction set, interleaved with the "
                         f"portable build: {statistics.median(ns[()]) / statistics.median(ns[native_flags]):.2f}x;"
                         f" checksums differ by {abs(checksums[native_flags] - ref_sum) / max(1.0, abs(ref_sum)):.1e}"
                         " (relative)"))
    # No sample of the run is rejected and the detector feeds nothing back, so
    # the estimator alone must give the monitor's estimates, bit for bit.
    if checksums["estimator"] != ref_sum:
        raise RuntimeError(f"the estimator-only build's checksum {checksums['estimator']!r} differs "
                           f"from the monitor's {ref_sum!r}: it does not do the same work")
    rows.append(row(g, "Panda PI step in a C loop, the estimator alone (no sample checks, no detector)",
                    "ns", ns["estimator"],
                    note="not a monitor: eqs 8 and 11 only (band, F_L, LDL^T with its pivot checks, "
                         "solve, gain, H xi), interleaved with the monitor's step: "
                         f"{statistics.median(ns['estimator']) / statistics.median(ns[()]):.2f}x of it; "
                         "same estimates bit for bit"))
    return rows


# ---------------------------------------------------------------- driver
def _replay_peak_rss_mb(log: Path, gains: Path, out: Path) -> float:
    """Peak resident memory (MB) of ``loadwatch replay`` on ``log`` in a fresh process."""
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so a child would
    # report this (large) benchmark process's peak.
    code = ("import re, sys; from design.cli import main; "
            f"c = main(['replay', {str(log)!r}, '--gains', {str(gains)!r}, '--out', {str(out)!r}, '--quiet']); "
            "print(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1)); sys.exit(c)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(proc.stdout.strip().splitlines()[-1]) / 1024.0


def bench_logs(quick: bool) -> list[dict[str, Any]]:
    import numpy as np

    from design.assembly.monitors import build_monitors
    from design.assembly.plant import build_compiled_replay, build_numeric_models
    from design.logs import log_from_run, write_log
    from design.validation.recording import simulate_to_log
    from observers import verify_gains
    from sim.replay import LoggedSamples, replay_rows

    g = "logs"
    spec = _paper_spec()
    gains = _gains(spec)
    table = verify_gains(gains)
    models = build_numeric_models(spec)
    with tempfile.TemporaryDirectory(prefix="lw-logs-") as tmp:
        tmp_path = Path(tmp)
        _, result = simulate_to_log(spec, tmp_path / "run.csv", "paper-overloads", "pid")
        t, cols, meta = log_from_run(result)
        fast = build_compiled_replay(spec, gains)
        rows_n = t.size
        c_rates, n_rates = [], []
        for _ in range(2 if quick else 5):
            t0 = time.perf_counter()
            fast.rows(cols["q"], cols["qd"], cols["qdd_d"], cols["tau_pid"])
            c_rates.append(rows_n / (time.perf_counter() - t0))
        for _ in range(1 if quick else 3):
            t0 = time.perf_counter()
            replay_rows(LoggedSamples(models.terms, 2), build_monitors(spec, table), cols["q"], cols["qd"],
                        cols["qdd_d"], cols["tau_pid"], None)
            n_rates.append(rows_n / (time.perf_counter() - t0))
        rows = [row(g, "replay through 4 monitors, compiled (15 s log)", "rows/s", c_rates, target=1e6,
                    sense="min"),
                row(g, "replay through 4 monitors, numpy runtime (15 s log)", "rows/s", n_rates),
                row(g, "compiled vs numpy replay, same rows", "x",
                    statistics.median(c_rates) / statistics.median(n_rates))]
        gains_path = tmp_path / "gains.json"
        gains_path.write_text(json.dumps(gains))
        plain = {k: v for k, v in cols.items() if not k.startswith("truth")}
        meta = {k: v for k, v in meta.items() if k != "spec_sha256"}
        peaks = {}
        for minutes in (1, 10 if quick else 60):
            reps = int(minutes * 60 / 15)
            path = write_log(tmp_path / f"log{minutes}.parquet", np.arange(rows_n * reps) * 1e-3,
                             {k: np.tile(v, (reps, 1)) for k, v in plain.items()}, meta)
            peaks[minutes] = _replay_peak_rss_mb(path, gains_path, tmp_path / f"out{minutes}")
            path.unlink()
        long = max(peaks)
        rows += [row(g, "loadwatch replay peak memory, 1-minute log", "MB", peaks[1]),
                 row(g, f"loadwatch replay peak memory, {long}-minute log", "MB", peaks[long]),
                 row(g, f"peak memory, {long}-minute / 1-minute log", "x", peaks[long] / peaks[1],
                     target=1.1)]
    return rows


def _identify_seed(seed: int, folder: str) -> dict[str, Any]:
    """One simulated identification experiment of ``paper-2dof``: z-scores against the truth."""
    from design.identification import FRICTION_PARAMETERS, experiment_text, identify_logs
    from design.spec import load_spec
    from design.validation.recording import simulate_to_log

    base = load_spec(example="paper-2dof")
    here = Path(folder) / f"seed{seed}"
    here.mkdir()
    text, plan = experiment_text(base, None, here / "experiment.yaml", seed=seed)
    (here / "experiment.yaml").write_text(text)
    spec = load_spec(here / "experiment.yaml")
    t0 = time.perf_counter()
    logs = [simulate_to_log(spec, here / f"{name}.csv", name, "pid")[0] for name in plan.scenario_names]
    t1 = time.perf_counter()
    fit = identify_logs(spec, logs)
    t2 = time.perf_counter()
    out: dict[str, Any] = {"simulate_s": t1 - t0, "identify_s": t2 - t1, "points": [], "z": {},
                           "covered": {}, "experiment_s": plan.duration_s * len(logs)}
    for jf, truth in zip(fit.joints, base.friction.joints, strict=True):
        out["points"].append(jf.points)
        for name in FRICTION_PARAMETERS:
            true = getattr(truth, name)
            lo, hi = jf.interval[name]
            key = f"{name}{jf.joint}"
            out["z"][key] = (jf.estimate[name] - true) / jf.standard_error[name]
            out["covered"][key] = bool(lo <= true <= hi)
    for log in logs:
        log.unlink()
    return out


def _validation_outcomes(spec: Any, out: Path) -> dict[tuple[str, str, str], tuple[Any, ...]]:
    """Synthesize and validate ``spec``: per run, whether it passed, its false alarms and events."""
    from design.pipeline import synthesize_design, validate

    synthesize_design(spec, out, workers=1, show_progress=False)
    gains = json.loads((out / "gains.json").read_text())
    record = validate(spec, out, gains=gains, show_progress=False).record
    return {(r["scenario"], r["controller"], r["observer"]):
            (r["passed"], r["false_alarms"],
             tuple((c["name"], c["passed"]) for c in r["checks"])) for r in record["runs"]}


def _identified_design(folder: Path) -> dict[str, Any]:
    """Design from an identified spec and from the true friction; the same validation?"""
    from design.identification import experiment_text
    from design.pipeline import identify_friction
    from design.spec import load_spec, load_spec_text
    from design.validation.recording import simulate_to_log

    base = load_spec(example="paper-2dof")
    text, plan = experiment_text(base, None, folder / "experiment.yaml", seed=0)
    (folder / "experiment.yaml").write_text(text)
    exp = load_spec(folder / "experiment.yaml")
    logs = [simulate_to_log(exp, folder / f"{n}.csv", n, "pid")[0] for n in plan.scenario_names]
    identify_friction(base, None, logs, folder / "identified.yaml")
    identified = load_spec(folder / "identified.yaml")
    truth = load_spec_text("extends: paper-2dof\nname: paper-2dof-true-friction\n"
                           "controller: {mismatch: {friction: 0.0, load_friction: 0.0}}\n",
                           str(folder / "truth.yaml"), folder)
    a = _validation_outcomes(truth, folder / "truth")
    b = _validation_outcomes(identified, folder / "identified")
    same = sum(a[k] == b.get(k) for k in a)
    return {"runs": len(a), "same": same, "passed": (sum(v[0] for v in a.values()),
                                                     sum(v[0] for v in b.values())),
            "bounds": identified.lmi.model_error_bounds.to_mapping()}


def bench_identification(quick: bool) -> list[dict[str, Any]]:
    """Coverage of the identified friction's 95 % intervals over seeded simulated experiments."""
    from concurrent.futures import ProcessPoolExecutor

    from design.identification import FRICTION_PARAMETERS

    g = "identification"
    seeds = list(range(10 if quick else 50))
    with tempfile.TemporaryDirectory(prefix="lw-identify-") as tmp, \
            ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        runs = list(pool.map(_identify_seed, seeds, [tmp] * len(seeds)))
        design = _identified_design(Path(tmp))
    rows = []
    for joint in (1, 2):
        for name in FRICTION_PARAMETERS:
            key = f"{name}{joint}"
            z = [r["z"][key] for r in runs]
            share = sum(r["covered"][key] for r in runs) / len(runs)
            rows.append(row(g, f"joint {joint} {name}: truth inside the 95 % interval", "fraction",
                            share, target=0.9, sense="min",
                            note=f"{len(runs)} seeds; (estimate - truth) / standard error: mean "
                                 f"{statistics.mean(z):+.2f}, spread {statistics.stdev(z):.2f} (1 if calibrated)"))
    pooled = [r["covered"][k] for r in runs for k in r["covered"]]
    z_all = [r["z"][k] for r in runs for k in r["z"]]
    rows.append(row(g, "all parameters pooled: truth inside the 95 % interval", "fraction",
                    sum(pooled) / len(pooled), target=(0.92, 0.98), sense="range",
                    note=f"{len(pooled)} intervals; the band is 0.95 +- 3.4 binomial standard "
                         f"deviations: narrower or wider intervals than stated fail; normalised errors "
                         f"mean {statistics.mean(z_all):+.2f}, spread {statistics.stdev(z_all):.2f}"))
    rows.append(row(g, "validation runs alike: identified vs true-friction design", "fraction",
                    design["same"] / design["runs"], target=1.0, sense="min",
                    note=f"seed 0's experiment; {design['runs']} runs (scenario x controller x "
                         f"observer), passed {design['passed'][0]} / {design['passed'][1]}; the "
                         f"identified spec's bounds {design['bounds']}"))
    rows.append(row(g, "identify: 3 logs of the experiment, both joints fitted", "s",
                    [r["identify_s"] for r in runs],
                    note=f"{runs[0]['experiment_s']:.0f} s of 1 kHz data; {runs[0]['points']} points per "
                         "joint; simulating them took a median "
                         f"{statistics.median(r['simulate_s'] for r in runs):.1f} s (Python loop)"))
    return rows


def _run_group(name: str, quick: bool, part: Path) -> None:
    _limit_threads()
    fn = {"simulation": bench_simulation, "campaign": bench_campaign,
          "synthesis": bench_synthesis, "runtime": bench_runtime, "robots": bench_robots,
          "logs": bench_logs, "identification": bench_identification}[name]
    t0 = time.perf_counter()
    rows = fn(quick)
    part.write_text(json.dumps({"rows": rows, "wall_time_s": time.perf_counter() - t0}))


def _fmt(x: float | None, unit: str) -> str:
    if x is None:
        return "-"
    if unit == "bool":
        return "yes" if x >= 1 else "no"
    a = abs(x)
    if a != 0 and (a < 1e-2 or a >= 1e5):
        return f"{x:.2e}"
    return f"{x:.3g}" if a < 100 else f"{x:.0f}"


def _target(r: dict[str, Any]) -> str:
    t = r["target"]
    if t is None:
        return "-"
    if r["sense"] == "range":
        return f"{t[0]:g}..{t[1]:g}"
    if r["unit"] == "bool":
        return "yes"
    return ("<= " if r["sense"] == "max" else ">= ") + _fmt(t, r["unit"])


def print_table(rows: list[dict[str, Any]]) -> None:
    """The results as a fixed-width table."""
    head = ("figure", "unit", "median", "min-max", "target", "ratio", "result")
    body = []
    for r in rows:
        spread = "-" if r["min"] is None else (
            _fmt(r["min"], r["unit"]) if r["repeats"] <= 1 else f"{_fmt(r['min'], r['unit'])}-{_fmt(r['max'], r['unit'])}")
        result = {True: "PASS", False: "FAIL", None: ""}[r["passed"]]
        if r["median"] is None:
            result = "N/A"
        ratio = "-" if r["ratio"] is None or r["sense"] == "range" else f"{r['ratio']:.2f}"
        body.append((r["figure"], r["unit"], _fmt(r["median"], r["unit"]), spread, _target(r), ratio, result))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body, strict=True)]
    line = "  ".join(f"{{:<{w}}}" for w in widths)
    print(line.format(*head))
    print("  ".join("-" * w for w in widths))
    group = None
    for r, b in zip(rows, body, strict=True):
        if r["group"] != group:
            group = r["group"]
            print(f"[{group}]")
        print(line.format(*b))
    notes = [(r["figure"], r["note"]) for r in rows if r["note"]]
    if notes:
        print("\nnotes:")
        for fig, note in notes:
            print(f"  {fig}: {note}")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("loadwatch", "numpy", "casadi", "cvxpy", "clarabel", "scipy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark groups; 0 when every target is met, 1 otherwise."""
    p = argparse.ArgumentParser(prog="benchmarks/run.py", description=__doc__.split("\n")[0])
    p.add_argument("--only", help=f"comma-separated groups of {', '.join(GROUPS)}")
    p.add_argument("--quick", action="store_true", help="fewer runs and repeats (smoke test)")
    p.add_argument("--out", default=str(HERE / "results.json"), help="results file")
    p.add_argument("--merge", action="store_true",
                   help="replace only the groups run in an existing results file")
    p.add_argument("--group", help=argparse.SUPPRESS)
    p.add_argument("--part", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.group:
        _run_group(args.group, args.quick, Path(args.part))
        return 0
    groups = GROUPS if not args.only else tuple(x.strip() for x in args.only.split(","))
    unknown = [x for x in groups if x not in GROUPS]
    if unknown:
        p.error(f"--only: unknown group(s) {', '.join(unknown)}; expected {', '.join(GROUPS)}")
    rows: list[dict[str, Any]] = []
    walls: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="lw-bench-") as tmp:
        env = {**os.environ, "LOADWATCH_CACHE_DIR": os.environ.get("LOADWATCH_CACHE_DIR", str(Path(tmp) / "cache"))}
        for name in groups:
            print(f"benchmark group {name} ...", file=sys.stderr, flush=True)
            part = Path(tmp) / f"{name}.json"
            cmd = [sys.executable, str(Path(__file__).resolve()), "--group", name, "--part", str(part)]
            if args.quick:
                cmd.append("--quick")
            proc = subprocess.run(cmd, env=env, check=False)
            if proc.returncode != 0 or not part.is_file():
                print(f"benchmark group {name} failed (exit {proc.returncode})", file=sys.stderr)
                return 2
            got = json.loads(part.read_text())
            rows += got["rows"]
            walls[name] = got["wall_time_s"]
            print(f"  done in {got['wall_time_s']:.0f} s", file=sys.stderr, flush=True)
    print_table(rows)
    targeted = [r for r in rows if r["target"] is not None or r["passed"] is False]
    failed = [r for r in targeted if not r["passed"]]
    print(f"\n{len(targeted) - len(failed)}/{len(targeted)} targets met")
    now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    dates = {name: now for name in groups}
    out = Path(args.out)
    if args.merge and out.is_file():
        old = json.loads(out.read_text())
        kept = [r for r in old["rows"] if r["group"] not in groups]
        order = {name: i for i, name in enumerate(GROUPS)}
        rows = sorted(kept + rows, key=lambda r: order.get(r["group"], len(order)))
        walls = {**{k: v for k, v in old.get("group_wall_time_s", {}).items() if k not in groups}, **walls}
        before = old.get("group_date_utc") or {k: old["date_utc"] for k in old.get("group_wall_time_s", {})}
        dates = {**{k: v for k, v in before.items() if k not in groups}, **dates}
    record = {"schema_version": 1, "date_utc": now,
              "quick": args.quick, "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                                "processor": platform.machine()},
              "versions": _versions(), "group_wall_time_s": walls, "group_date_utc": dates, "rows": rows}
    staging = out.with_suffix(".json.part")
    staging.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(staging, out)
    print(f"wrote {out}")
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
