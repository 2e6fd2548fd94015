"""Gain-scheduled PI observers of eq 11: one certified gain per cell.

For every cell of the partition (:mod:`design.synthesis.partition`) the LMIs of
:mod:`design.synthesis.lmi` are solved over the cell's polytopes, the gain is mapped back
from scaled torque coordinates, discretised at the controller's sample time
and verified independently of the solver (:mod:`design.synthesis.verify`).  Cells whose
numeric problems coincide (mirror symmetry of the configuration, velocity signs) are
solved once.  Cells are solved in parallel processes, each solver and BLAS
single-threaded, or on a Dask cluster (``dask_scheduler``).  With
``lyapunov: common`` the cells of each group (same observable joints and
velocity signs) share one Lyapunov matrix, which certifies switching between
them.

An infeasible cell is a result with a diagnosis, never an exception.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import replace
from typing import Any

from threadpoolctl import threadpool_limits

from design.spec import DesignSpec, spec_from_mapping
from design.synthesis.cells import (
    CellDesign,
    SynthesisResult,
    cell_lmi_data,
    diagnose_infeasible,
    discretise_chain,
    unobservable_diagnosis,
    unscale_gain,
)
from design.synthesis.groups import solve_groups
from design.synthesis.kalman import kalman_cells
from design.synthesis.lmi import LMIData, LMISolution, lmi_digest, problem_for
from design.synthesis.lpv import LPVData, build_lpv_data, cell_polytope
from design.synthesis.partition import Cell, Partition, build_partition
from design.synthesis.verify import verify_cell
from design.synthesis.workspace import synthesize_workspace
from design.workers import dask_client, exit_with_parent

__all__ = ["diagnose_infeasible", "finish_cell", "synthesize"]


# ------------------------------------------------------------------ solving
def _solve_payload(args: tuple[LMIData, str]) -> LMISolution:
    data, formulation = args
    return problem_for(data, formulation).solve(data)


def _init_worker(spec_mapping: dict[str, Any], spec_sha256: str) -> None:
    exit_with_parent()  # a killed synthesis leaves no solver running
    _load_model(spec_mapping, spec_sha256)


def _load_model(spec_mapping: dict[str, Any], spec_sha256: str) -> None:
    # The pool supplies the parallelism; every solver and BLAS runs one thread.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "RAYON_NUM_THREADS"):
        os.environ[var] = "1"
    threadpool_limits(1)
    # A forked worker inherits the caller's model, with its mapped CasADi
    # functions and compiled LMI problems; a spawned one builds its own.
    inherited = _WORKER.get("spec")
    if inherited is None or inherited.sha256 != spec_sha256:
        spec = spec_from_mapping(spec_mapping)
        _WORKER.update(spec=spec, lpv=build_lpv_data(spec))


_WORKER: dict[str, Any] = {}
_CLUSTER_LOCK = threading.Lock()


def _on_cluster(fn: Callable[[Any], Any], spec_mapping: dict[str, Any], spec_sha256: str,
                item: Any) -> Any:
    """``fn(item)`` on a Dask worker, which builds the spec's model once per process.

    A long-lived worker that served another synthesis (another spec) rebuilds
    it.  The model and the compiled LMI problems are per process, so the
    threads of one worker run these tasks one at a time (a synthesis scales
    with worker processes: start them with one thread each).
    """
    with _CLUSTER_LOCK:
        _load_model(spec_mapping, spec_sha256)
        return fn(item)


def _finish_payload(d: CellDesign) -> CellDesign:
    finish_cell(_WORKER["spec"], _WORKER["lpv"], d)
    return d


def _finish_chunk(batch: list[CellDesign]) -> list[CellDesign]:
    return [_finish_payload(d) for d in batch]


def _cell_chunk(cells: list[Cell]) -> list[CellDesign]:
    return [_cell_payload(c) for c in cells]


class _Tasks:
    """Solves and verifications: serially, in one process pool, or on a Dask cluster."""

    def __init__(self, spec: DesignSpec, n_workers: int, lpv: LPVData | None = None,
                 dask_scheduler: str | None = None) -> None:
        self.n_workers = n_workers
        self._pool: Any = None
        self._client: Any = None
        self._remote: tuple[dict[str, Any], str] | None = None
        if dask_scheduler:
            self._connect(spec, dask_scheduler)
        elif n_workers > 1:
            if lpv is not None:
                _WORKER.update(spec=spec, lpv=lpv)  # for workers forked from here
            self._pool = ProcessPoolExecutor(
                max_workers=n_workers, initializer=_init_worker,
                initargs=(spec.to_mapping(), spec.sha256),
            )

    def _connect(self, spec: DesignSpec, address: str) -> None:
        self._client = dask_client(address)
        self.n_workers = sum(self._client.nthreads().values())
        self._pool = self._client.get_executor(pure=False)
        self._remote = (spec.to_mapping(), spec.sha256)

    @property
    def pooled(self) -> bool:
        """Tasks go to a process pool or a cluster (else they run here, in order)."""
        return self._pool is not None

    def _task(self, fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
        """``fn`` as the pool runs it: on a cluster, with the model loaded first."""
        if self._remote is None:
            return fn
        return functools.partial(_on_cluster, fn, *self._remote)

    def map(self, fn: Callable[[Any], Any], items: list[Any],
            progress: Callable[[int], None] | None) -> list[Any]:
        if self._pool is None:
            out = []
            for item in items:
                out.append(fn(item))
                if progress:
                    progress(1)
            return out
        # Small chunks: the phases end at a barrier, where a long tail idles a worker.
        chunk = max(1, len(items) // (16 * self.n_workers))
        out = []
        for res in self._pool.map(self._task(fn), items, chunksize=chunk):
            out.append(res)
            if progress:
                progress(1)
        return out

    def pipeline(self, cells: list[Cell], formulation: str,
                 progress: Callable[[int, int], None] | None) -> tuple[list[CellDesign], int]:
        """Polytopes, distinct solves and verifications as one stream of tasks.

        Polytopes are taken in partition order as they arrive; a distinct
        problem's solve is queued when its first cell is reached, and a
        cell's verification as soon as its problem is solved, so no phase
        waits for the slowest task of the one before.  The results are those
        of the phased (serial) route: the same problems are solved once
        each, by the first cell in partition order.
        """
        assert self._pool is not None
        pool = self._pool
        chunk = max(1, min(8, len(cells) // (16 * self.n_workers)))
        designs: list[CellDesign | None] = [None] * len(cells)
        order: dict[str, int] = {}  # digest -> first cell index
        solutions: dict[str, LMISolution] = {}
        waiting: dict[str, list[CellDesign]] = {}
        futures: dict[Any, tuple[str, Any]] = {}
        done_cells = 0

        def finish(batch: list[CellDesign]) -> None:
            for i in range(0, len(batch), chunk):
                futures[pool.submit(finish_task, batch[i : i + chunk])] = ("finish", None)

        finish_task, cell_task, solve_task = (self._task(f) for f in (_finish_chunk, _cell_chunk, _solve_payload))
        for i in range(0, len(cells), chunk):
            futures[pool.submit(cell_task, cells[i : i + chunk])] = ("cells", None)
        arrived: dict[int, CellDesign] = {}
        next_index = 0
        while futures:
            finished, _ = wait(list(futures), return_when=FIRST_COMPLETED)
            for fut in finished:
                kind, key = futures.pop(fut)
                result = fut.result()
                if kind == "cells":
                    for d in result:
                        arrived[d.cell.index] = d
                    # Owners in partition order, as the serial route assigns them.
                    while next_index in arrived:
                        d = arrived.pop(next_index)
                        next_index += 1
                        if d.status != "pending":
                            designs[d.cell.index] = d
                            done_cells += 1
                            continue
                        digest = lmi_digest(d.lmi, formulation)
                        if digest not in order:
                            order[digest] = d.cell.index
                            waiting[digest] = [d]
                            futures[pool.submit(solve_task, (d.lmi, formulation))] = ("solve", digest)
                            continue
                        d.shared_with = order[digest]
                        if digest in solutions:
                            d.solution = solutions[digest]
                            finish([d])
                        else:
                            waiting[digest].append(d)
                elif kind == "solve":
                    solutions[key] = result
                    for d in waiting[key]:
                        d.solution = result
                    finish(waiting.pop(key))
                else:
                    for d in result:
                        designs[d.cell.index] = d
                        done_cells += 1
                if progress:
                    progress(done_cells, len(cells))
        assert all(d is not None for d in designs)
        return [d for d in designs if d is not None], len(order)

    def close(self) -> None:
        if self._client is not None:
            self._pool.shutdown(wait=False)  # cancels what an error left queued
            self._client.close()
        elif self._pool is not None:
            # After an error, queued tasks are dropped rather than run to no end.
            self._pool.shutdown(wait=True, cancel_futures=True)
        _WORKER.clear()


def synthesize(
    spec: DesignSpec,
    *,
    workers: int | None = None,
    dask_scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SynthesisResult:
    """Solve, discretise and verify the PI observer of every cell.

    Parameters
    ----------
    spec:
        A spec with ``scheduling`` and ``lmi`` sections.
    workers:
        Processes (default: ``spec.lmi.workers``; 0 = one per core).
    dask_scheduler:
        Address of a Dask scheduler (``tcp://host:8786``): the polytopes,
        solves and verifications run on its workers instead of local
        processes (``workers`` is then unused).  A workspace design is one
        LMI problem and runs here whatever is given.
    progress:
        Called as ``progress(done, total)``: in one process over the distinct
        problems to solve, then the cells to verify; with a pool over the
        cells finished.

    Notes
    -----
    With ``workers > 1`` one process pool builds the cells' polytopes, solves
    the distinct problems (equal ones are found here and solved once) and
    verifies every cell; a Dask cluster runs the same tasks, and its results
    are the local ones.
    """
    if spec.scheduling is None or spec.lmi is None:
        raise ValueError("synthesis needs the spec's 'scheduling' and 'lmi' sections")
    if spec.scheduling.structure == "workspace":
        result = synthesize_workspace(spec, progress=progress)
        result.kalman = kalman_cells(spec, result.cells, result.lpv)
        return result
    start = time.perf_counter()
    lpv = build_lpv_data(spec)
    partition = build_partition(spec)
    n_workers = workers if workers is not None else spec.lmi.workers
    n_workers = max(1, min(n_workers or (os.cpu_count() or 1), len(partition.cells)))
    tasks = _Tasks(spec, n_workers, lpv, dask_scheduler)
    try:
        designs, unique = _solve_and_verify(spec, lpv, partition, tasks, progress)
    finally:
        tasks.close()
    result = _after_retries(spec, lpv, partition, designs, start, unique, tasks.n_workers)
    result.cluster = dask_scheduler or None
    result.kalman = kalman_cells(spec, result.cells, lpv)  # the baseline, cell for cell
    return result


def _cell_design(spec: DesignSpec, lpv: LPVData, cell: Cell) -> CellDesign:
    poly = cell_polytope(spec, lpv, cell)
    reason = unobservable_diagnosis(poly)
    if reason:
        return CellDesign(cell, poly, "infeasible", None, {}, diagnosis=reason)
    data, scales = cell_lmi_data(spec, poly)
    return CellDesign(cell, poly, "pending", data, scales)


def _cell_payload(cell: Cell) -> CellDesign:
    return _cell_design(_WORKER["spec"], _WORKER["lpv"], cell)


def _solve_and_verify(spec: DesignSpec, lpv: LPVData, partition: Partition, tasks: _Tasks,
                      progress: Callable[[int, int], None] | None) -> tuple[list[CellDesign], int]:
    """Polytopes and LMI data per cell, each distinct problem solved once, every cell verified."""
    assert spec.lmi is not None
    formulation = spec.lmi.formulation
    if tasks.pooled and spec.lmi.lyapunov == "per_cell":
        return tasks.pipeline(list(partition.cells), formulation, progress)
    if tasks.pooled:
        designs = tasks.map(_cell_payload, list(partition.cells), None)
    else:
        designs = [_cell_design(spec, lpv, cell) for cell in partition.cells]
    pending = [d for d in designs if d.status == "pending"]
    payloads: list[tuple[LMIData, str]] = []
    if spec.lmi.lyapunov == "common":
        unique = solve_groups(spec, pending, progress)
        total = len(pending)
    else:
        keys: dict[str, int] = {}
        owner: dict[str, int] = {}
        for d in designs:
            if d.status != "pending":
                continue
            key = lmi_digest(d.lmi, formulation)
            if key not in keys:
                keys[key] = len(payloads)
                payloads.append((d.lmi, formulation))
                owner[key] = d.cell.index
            else:
                d.shared_with = owner[key]
        unique = len(payloads)
        total = unique + len(pending)
    done = 0

    def advance(k: int) -> None:
        nonlocal done
        done += k
        if progress:
            progress(done, total)

    if payloads:
        solutions = tasks.map(_solve_payload, payloads, advance)
        for d in pending:
            d.solution = solutions[keys[lmi_digest(d.lmi, formulation)]]
    if tasks.pooled:
        finished = iter(tasks.map(_finish_payload, pending, advance))
        designs = [next(finished) if d.status == "pending" else d for d in designs]
    else:
        for d in pending:
            finish_cell(spec, lpv, d)
            advance(1)
    return designs, unique


def _after_retries(spec: DesignSpec, lpv: LPVData, partition: Partition, designs: list[CellDesign],
                   start: float, unique: int, n_workers: int) -> SynthesisResult:
    """Re-solve cells the solver left inaccurate or broke down on, then collect the result."""
    assert spec.lmi is not None
    formulation = spec.lmi.formulation
    retried: dict[str, CellDesign] = {}
    for d in designs:
        failed = d.status in ("failed_verification", "solver_error") and d.solution is not None
        if failed and d.solution.status in ("optimal_inaccurate", "solver_error") and spec.lmi.lyapunov == "per_cell":
            key = lmi_digest(d.lmi, formulation)
            if key in retried:
                _adopt(spec, lpv, d, retried[key])
            else:
                _retry_with_larger_margin(spec, lpv, d)
                retried[key] = d
    return SynthesisResult(
        spec=spec,
        partition=partition,
        lpv=lpv,
        cells=designs,
        wall_time_s=time.perf_counter() - start,
        unique_problems=unique,
        workers=n_workers,
    )


def finish_cell(spec: DesignSpec, lpv: LPVData, d: CellDesign) -> None:
    """Unscale, discretise and verify a solved cell (sets its status)."""
    assert spec.lmi is not None
    sol = d.solution
    if sol is None or sol.status not in ("optimal", "optimal_inaccurate") or sol.P is None:
        status = "solver_error" if sol is None or sol.status == "solver_error" else "infeasible"
        d.status = status
        d.diagnosis = diagnose_infeasible(spec, d)
        return
    n = spec.n_joints
    d.gain = unscale_gain(sol.Y, sol.P, n, d.scaling)
    d.discrete = discretise_chain(n, d.gain, spec.controller.sample_time_s)
    d.verification = verify_cell(d, lpv, formulation=spec.lmi.formulation, seed=d.cell.index)
    certified = d.verification.get("certified_objective")
    d.objective = None if certified is None else certified * d.scaling["output_scale_Nm"]
    if not d.verification["passed"] and sol.Y_solved is not None:
        # The least-residual step judged the LMIs only; the discrete checks
        # may still reject its gain: verify the solver's own instead.
        d.solution = sol.as_solved()
        finish_cell(spec, lpv, d)
        return
    d.status = "verified" if d.verification["passed"] else "failed_verification"
    if not d.verification["passed"]:
        d.diagnosis = "; ".join(d.verification["failures"])
    elif sol.status == "optimal_inaccurate":
        d.diagnosis = "solver reported optimal_inaccurate; the independent verification passed"


def _adopt(spec: DesignSpec, lpv: LPVData, d: CellDesign, solved: CellDesign) -> None:
    d.solution = solved.solution
    d.shared_with = solved.cell.index
    finish_cell(spec, lpv, d)
    d.diagnosis = solved.diagnosis


def _retry_with_larger_margin(spec: DesignSpec, lpv: LPVData, d: CellDesign) -> None:
    """Re-solve an inaccurate or failed cell asking for 10x the margin; verify at the spec's.

    An interior-point solver that stops short of its tolerances may return
    LMIs that hold with less slack than asked, or break down near the edge of
    feasibility.  Asking for more slack and checking for the original amount
    is sound: the exported certificate is still checked against the spec's
    margin.
    """
    assert spec.lmi is not None
    wider = replace(d.lmi, margin=10 * d.lmi.margin)
    first = d.diagnosis
    d.solution = problem_for(wider, spec.lmi.formulation).solve(wider)
    d.shared_with = None
    finish_cell(spec, lpv, d)
    note = f"re-solved with 10x margin after: {first}"
    d.diagnosis = note if not d.diagnosis else f"{note}; then: {d.diagnosis}"
