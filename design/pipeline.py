"""The workbench's jobs as functions returning records: synthesize, validate, campaign, run.

Each stage lives in its subpackage (:mod:`design.synthesis`,
:mod:`design.validation`, :mod:`design.report`); this module strings them
together as ``loadwatch run`` does, with progress on stderr.  The command line
(:mod:`design.cli`) is a thin shell over these functions.
"""

from __future__ import annotations

import hashlib
import io
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from design.errors import UsageError
from design.identification import (
    ExperimentPlan,
    FrictionFit,
    experiment_text,
    extends_reference,
    fragment_text,
    identify_logs,
)
from design.records import (
    atomic_write_bytes,
    atomic_write_json,
    check_gains_pair,
    json_bytes,
    read_record,
)
from design.report.figures import friction_fit_figure
from design.report.render import write_report
from design.spec import DesignSpec
from design.synthesis.cells import SynthesisResult
from design.synthesis.export import design_record, write_design
from design.synthesis.solve import synthesize
from design.validation.campaign import CampaignOutcome, run_campaign, run_training
from design.validation.learning import MIN_VISITS, learn_scales, same_scales, scales_digest
from design.validation.recording import simulate_to_log
from design.validation.replay import ReplayOutcome, replay_log
from design.validation.validate import ValidationOutcome, validate
from observers import load_gains, verify_gains

__all__ = [
    "IdentifyOutcome",
    "RunOutcome",
    "SynthesisOutcome",
    "ValidationOutcome",
    "ReplayOutcome",
    "campaign_stage",
    "find_gains",
    "identify_friction",
    "learn_thresholds",
    "replay_stage",
    "run_all",
    "simulate_to_log",
    "synthesize_design",
    "validate",
    "write_experiment",
]


def _bar(desc: str, unit: str, enabled: bool) -> tqdm:
    # disable=None: drawn on a terminal only, so logs and pipes stay clean.
    return tqdm(desc=desc, unit=unit, file=sys.stderr, disable=None if enabled else True)


def _follow(bar: tqdm) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``bar``."""

    def report(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    return report


@dataclass
class SynthesisOutcome:
    """What :func:`synthesize_design` produced."""

    result: SynthesisResult
    record: dict[str, Any]
    files: list[Path]

    @property
    def feasible(self) -> bool:
        """Every cell verified."""
        return self.result.feasible


def synthesize_design(
    spec: DesignSpec,
    out_dir: Path,
    *,
    workers: int | None = None,
    dask_scheduler: str | None = None,
    show_progress: bool = True,
    command: str = "",
) -> SynthesisOutcome:
    """Synthesise and verify the PI observer of every cell; write gains and record.

    Writes ``gains.json`` (verified cells only, exact floats) and
    ``design.json`` (every cell, with its diagnosis) atomically.
    """
    if spec.scheduling is None or spec.lmi is None:
        raise UsageError(
            f"{spec.name}: synthesis needs the spec's 'scheduling' and 'lmi' sections"
        )
    with _bar("synthesize", "task", show_progress) as bar:
        result = synthesize(spec, workers=workers, dask_scheduler=dask_scheduler, progress=_follow(bar))
    record = design_record(result, command)  # once: its frequency responses take a while
    files = write_design(result, Path(out_dir), command, record=record)
    return SynthesisOutcome(result, record, files)


def find_gains(out_dir: Path, gains: Path | None, *, relearning: bool = False
               ) -> dict[str, Any] | None:
    """The gains to validate: ``gains`` if given, else ``out_dir/gains.json`` if present.

    ``relearning``: for :func:`learn_thresholds`, which starts from the
    synthesis's gains, so a pair torn by an interrupted learning is accepted
    (:func:`design.records.check_gains_pair`).
    """
    path = gains if gains is not None else Path(out_dir) / "gains.json"
    if gains is None and not path.is_file():
        return None
    if gains is None:
        check_gains_pair(Path(out_dir), relearning=relearning)
    return load_gains(path)


def campaign_stage(
    spec: DesignSpec,
    out_dir: Path,
    *,
    gains: dict[str, Any] | None,
    workers: int = 0,
    dask_scheduler: str | None = None,
    resume: bool = False,
    show_progress: bool = True,
) -> CampaignOutcome:
    """Run the spec's Monte Carlo campaign with a progress bar (see :mod:`design.validation.campaign`).

    With learned scales in ``gains`` whose fits ``out_dir/design.json`` holds,
    the constant scales the same fit sets are scored beside them.
    """
    assert spec.campaign is not None
    if spec.campaign.learned_thresholds is not None and not (gains or {}).get("learned_thresholds"):
        print(f"{spec.name}: campaign.learned_thresholds is set but the gains hold no learned "
              "scales (run loadwatch learn); the campaign scores the spec's rule only",
              file=sys.stderr)
    with _bar("campaign", "run", show_progress) as bar:
        return run_campaign(
            spec, out_dir, gains=gains, workers=workers, dask_scheduler=dask_scheduler,
            resume=resume, progress=_follow(bar), constant_scales=_constant_scales(out_dir, gains),
        )


def _constant_scales(out_dir: Path, gains: dict[str, Any] | None) -> dict[str, list[float]] | None:
    """Per monitor and joint, the constant scale of the learning's fit (None: no such fit here).

    Read from ``design.json`` when it records the fit of the gains' own learned
    scales (same training facts and scales), else nothing is compared.
    """
    learned = (gains or {}).get("learned_thresholds")
    path = Path(out_dir) / "design.json"
    if not learned or not path.is_file():
        return None
    fit = read_record(path, "loadwatch.design").get("learned_thresholds")
    if not fit or fit.get("training") != learned["training"] or not same_scales(
            fit.get("scales"), learned["scales"]):
        return None
    return {name: [j["pooled_scale"] for j in joints] for name, joints in fit["fits"].items()}


def learn_thresholds(
    spec: DesignSpec,
    out_dir: Path,
    *,
    gains: dict[str, Any],
    workers: int = 0,
    dask_scheduler: str | None = None,
    resume: bool = False,
    show_progress: bool = True,
) -> tuple[dict[str, Any], list[Path], dict[str, Any]]:
    """Learn the threshold scales of ``campaign.learned_thresholds`` and put them in the gains.

    Runs the healthy training runs (:func:`design.validation.campaign.run_training`,
    resumable, in ``out_dir``), fits the scales
    (:func:`design.validation.learning.learn_scales`) and rewrites
    ``gains.json`` with them, then ``design.json`` with the new file's hash
    and the fits (``learned_thresholds``), each atomically, gains first (as
    synthesis writes the pair).  Returns the new gains, the files written and
    the fits (per monitor and joint, :func:`~design.validation.learning.learn_scales`).
    """
    camp = spec.campaign
    if camp is None or camp.learned_thresholds is None:
        raise UsageError(f"{spec.name}: learned thresholds need campaign.learned_thresholds")
    learned = camp.learned_thresholds
    base = {**gains, "learned_thresholds": None}  # the training runs measure the spec's rule
    with _bar("training runs", "run", show_progress) as bar:
        runs = run_training(spec, out_dir, gains=base, workers=workers,
                            dask_scheduler=dask_scheduler, resume=resume, progress=_follow(bar))
    diverged = sorted((r["diverged_at_s"], r["index"]) for r in runs if r["diverged_at_s"] is not None)
    if diverged:  # no threshold is learned from monitors that were handed unusable samples
        first_s, first = diverged[0]
        raise UsageError(f"campaign.learned_thresholds: the closed loop diverged in {len(diverged)} of "
                         f"{len(runs)} training runs (run {first} at {first_s:.3f} s); make the "
                         "controller stable over the campaign's draws before learning thresholds")
    try:
        fitted = learn_scales(runs, verify_gains(base), false_alarm_target=camp.false_alarm_target,
                              confidence=learned.confidence, seed=learned.seed)
    except ValueError as exc:  # too few observable training runs: the spec's to change
        raise UsageError(f"campaign.learned_thresholds.training_runs = {learned.training_runs}: "
                         f"{exc} (more training runs, or a trajectory that leaves the band)") from exc
    training = {"runs": learned.training_runs, "seed": learned.seed,
                "false_alarm_target": camp.false_alarm_target, "confidence": learned.confidence}
    new_gains = {**gains, "learned_thresholds": {"training": training, "scales": fitted["scales"]}}
    verify_gains(new_gains)  # what the runtime will read
    out_dir = Path(out_dir)
    gains_bytes = json_bytes(new_gains, digits=None)
    design_path = out_dir / "design.json"
    files = [out_dir / "gains.json"]
    atomic_write_bytes(out_dir / "gains.json", gains_bytes)
    if design_path.is_file():
        record = read_record(design_path, "loadwatch.design")
        record["gains_sha256"] = hashlib.sha256(gains_bytes).hexdigest()
        record["learned_thresholds"] = {"training": training, "fits": fitted["fits"],
                                        "scales": fitted["scales"], "min_visits": MIN_VISITS,
                                        "scales_sha256": scales_digest(fitted["scales"])}
        atomic_write_bytes(design_path, json_bytes(record, digits=8))
        files.append(design_path)
    return new_gains, files, fitted["fits"]


def replay_stage(
    spec: DesignSpec,
    log_path: Path,
    out_dir: Path,
    *,
    gains: dict[str, Any],
    rename: dict[str, str] | None = None,
    scale: dict[str, float] | None = None,
    topics: dict[str, str] | None = None,
    joint_names: list[str] | None = None,
    show_progress: bool = True,
) -> ReplayOutcome:
    """Replay a robot log through the designed monitors (progress: rows read), then write the report.

    ``out_dir`` may hold this spec's other records (the report shows them
    together); another spec's are refused before anything is written.
    """
    kinds = {"design.json": "loadwatch.design", "sim.json": "loadwatch.sim",
             "campaign.json": "loadwatch.campaign"}
    for name, kind in kinds.items():
        path = Path(out_dir) / name
        if path.is_file():
            other = read_record(path, kind).get("spec_sha256")
            if other != spec.sha256:
                raise UsageError(f"--out: {name} in {out_dir} is of another spec ({str(other)[:12]}, "
                                 f"not {spec.sha256[:12]}): replay into another folder")
    with _bar("replay", "row", show_progress) as bar:
        def progress(rows: int) -> None:
            bar.update(rows - bar.n)

        outcome = replay_log(spec, log_path, gains, out_dir, rename=rename, scale=scale,
                             topics=topics, joint_names=joint_names, progress=progress)
    _, files = write_report(Path(out_dir))
    outcome.files.extend(files)
    return outcome


def _yaml_out(out: Path) -> Path:
    """``--out`` of a spec to write: a ``.yaml`` / ``.yml`` file in a folder that exists."""
    out = Path(out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise UsageError(f"--out: {str(out)!r}: expected a file ending in .yaml or .yml")
    if not out.resolve().parent.is_dir():
        raise UsageError(f"--out: {str(out)!r}: its folder does not exist")
    return out


def write_experiment(spec: DesignSpec, spec_source: str | None, out: Path, **options: Any
                     ) -> ExperimentPlan:
    """Write the friction identification experiment for ``spec`` to ``out`` (a spec file).

    ``options`` are :func:`design.identification.experiment_plan`'s; the file
    is checked as a spec before it is written, and written atomically.
    """
    out = _yaml_out(out)
    text, plan = experiment_text(spec, spec_source, out, **options)
    atomic_write_bytes(out, text.encode("utf-8"))
    return plan


@dataclass
class IdentifyOutcome:
    """What :func:`identify_friction` wrote."""

    fit: FrictionFit
    files: list[Path]


def identify_friction(spec: DesignSpec, spec_source: str | None, logs: list[Path], out: Path, *,
                      rename: dict[str, str] | None = None, scale: dict[str, float] | None = None,
                      torque: str | None = None, topics: dict[str, str] | None = None,
                      joint_names: list[str] | None = None) -> IdentifyOutcome:
    """Fit the friction law to the logs' constant-speed segments; write the identified spec.

    Writes ``out`` (a spec that extends ``spec`` with the fitted friction and
    the model-error bounds of its intervals), ``<out stem>.identification.json``
    (estimates, standard errors, correlations, every segment) and
    ``<out stem>.residuals.png``.  All three are made before any is written,
    each written atomically.  ``topics`` and ``joint_names`` read ROS 2 bags
    (:class:`design.logs.rosbag.BagSource`).
    """
    out = _yaml_out(out)
    folder = out.resolve().parent
    fit = identify_logs(spec, logs, rename=rename, scale=scale, torque=torque, topics=topics,
                        joint_names=joint_names)
    text = fragment_text(fit, spec, extends_reference(spec, spec_source, out), out)
    record = fit.as_dict()
    figure = io.BytesIO()
    friction_fit_figure(record["joints"], figure, f"{spec.name}: static friction identified "
                        f"from {len(fit.segments)} constant-speed segments")
    files = [out, folder / f"{out.stem}.identification.json", folder / f"{out.stem}.residuals.png"]
    atomic_write_json(files[1], record, digits=None)
    atomic_write_bytes(files[2], figure.getvalue())
    atomic_write_bytes(out, text.encode("utf-8"))
    return IdentifyOutcome(fit, files)


@dataclass
class RunOutcome:
    """What :func:`run_all` produced, stage by stage."""

    exit_code: int
    stages: dict[str, str]
    files: list[Path]


def run_all(
    spec: DesignSpec,
    out_dir: Path,
    *,
    workers: int | None = None,
    dask_scheduler: str | None = None,
    resume: bool = False,
    show_progress: bool = True,
    command: str = "",
) -> RunOutcome:
    """Check, synthesize, learn thresholds, validate, campaign, report -- in that order.

    Thresholds are learned only when the campaign asks for it
    (``campaign.learned_thresholds``); validation and campaign then run the
    learned gains.

    A stage that fails does not stop the next ones that can still run: a
    design with infeasible cells is validated with the gains it has (the
    runtime holds where a cell has none), and the report explains what
    happened.  Exit code: 3 if the design is infeasible, else 1 if a check
    failed, else 0.
    """
    out_dir = Path(out_dir)
    files: list[Path] = []
    stages: dict[str, str] = {"check": "valid"}
    gains = None
    infeasible = False
    if spec.scheduling is not None and spec.lmi is not None:
        syn = synthesize_design(spec, out_dir, workers=workers, dask_scheduler=dask_scheduler,
                                show_progress=show_progress, command=command)
        files += syn.files
        infeasible = not syn.feasible
        stages["synthesize"] = "all cells verified" if syn.feasible else "infeasible cells"
        gains = find_gains(out_dir, None)
        if gains is not None and not gains["cells"]:
            gains = None
        if gains is not None and spec.campaign is not None and spec.campaign.learned_thresholds:
            gains, learned_files, _ = learn_thresholds(spec, out_dir, gains=gains, workers=workers or 0,
                                                    dask_scheduler=dask_scheduler, resume=resume,
                                                    show_progress=show_progress)
            files += learned_files
            stages["learn"] = f"{spec.campaign.learned_thresholds.training_runs} training runs"
        elif spec.campaign is not None and spec.campaign.learned_thresholds:
            stages["learn"] = "skipped (no verified PI gains to scale): the spec's rule runs unscaled"
    else:
        if spec.campaign is not None and spec.campaign.learned_thresholds:
            stages["learn"] = "skipped (no scheduling/lmi sections: no gains to scale)"
        stages["synthesize"] = "skipped (no scheduling/lmi sections)"
    val = validate(spec, out_dir, gains=gains, show_progress=show_progress, command=command)
    files += val.files
    stages["validate"] = "passed" if val.passed else "failed"
    campaign_ok = True
    if spec.campaign is not None:
        camp = campaign_stage(spec, out_dir, gains=gains, workers=workers or 0,
                              dask_scheduler=dask_scheduler, resume=resume,
                              show_progress=show_progress)
        files += camp.files
        designed = all(
            s is not None for o in camp.record["observers"].values()
            if not o["baseline"] for s in o["threshold_design"]["scale_per_joint"]
        )
        diverged = camp.record["diverged"]["runs"]
        campaign_ok = designed and not diverged
        stages["campaign"] = (f"{camp.completed} runs" + ("" if designed else ", no threshold meets the target")
                              + (f", {diverged} diverged (scored nowhere)" if diverged else ""))
    else:
        stages["campaign"] = "skipped (no campaign section)"
    _, report_files = write_report(out_dir, command=command)
    files += report_files
    stages["report"] = str(out_dir / "report.html")
    code = 3 if infeasible else (0 if val.passed and campaign_ok else 1)
    return RunOutcome(code, stages, files)
