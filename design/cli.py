"""``loadwatch`` command line: a thin shell over :mod:`design.pipeline`.

Exit codes: 0 every check passed; 1 a check failed; 2 a spec or usage error;
3 an infeasible design or a solver failure; 4 an internal error (a crash is
never a verdict: the traceback goes to a file named on stderr); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from design import __version__
from design.errors import SpecError, UsageError
from design.records import RecordError
from design.spec import (
    DesignSpec,
    example_names,
    example_text,
    load_spec,
    spec_json_schema,
    spec_warnings,
)
from observers.pi import ArtifactError

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INFEASIBLE, EXIT_INTERNAL = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 on usage errors too
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"loadwatch: error: {message}\n")


def _add_spec_arguments(p: argparse.ArgumentParser, optional: bool) -> None:
    p.add_argument(
        "spec",
        nargs="?" if optional else None,
        help="design spec (YAML)" + ("; default: the built-in paper-2dof example" if optional else ""),
    )
    p.add_argument("--example", metavar="NAME", help="use a built-in example: " + ", ".join(example_names()))


def _add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, metavar="N", help="processes (0 = one per core)")
    p.add_argument("--dask-scheduler", metavar="ADDRESS",
                   help="run the campaign (with run: the synthesis too) on a Dask cluster")
    p.add_argument("--resume", action="store_true", help="complete an interrupted campaign")


def _add_log_arguments(p: argparse.ArgumentParser, map_example: str, topic_example: str) -> None:
    """How a robot's own log is read: its column names, units and ROS 2 topics."""
    p.add_argument("--map", action="append", default=[], metavar="COLUMN=NAME",
                   help=f"the log's name for a column of the format (repeatable): {map_example}")
    p.add_argument("--scale", action="append", default=[], metavar="QUANTITY=FACTOR",
                   help="a factor applied on reading (repeatable): q=0.017453292519943295")
    p.add_argument("--topic", action="append", default=[], metavar="QUANTITY=TOPIC",
                   help="a ROS 2 bag's topic (repeatable): joint_states=/joint_states, "
                        f"{topic_example} (Float64MultiArray)")
    p.add_argument("--joints", metavar="NAME,NAME", help="a ROS 2 bag's joints, in the design's order")


def _log_options(args: argparse.Namespace) -> dict[str, Any]:
    """The reading options of :func:`_add_log_arguments`, parsed."""
    return {"rename": _pairs(args.map, "--map"), "scale": _scales(args.scale),
            "topics": _pairs(args.topic, "--topic") or None,
            "joint_names": [j.strip() for j in args.joints.split(",")] if args.joints else None}


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="loadwatch", description="Overload fault detection design workbench.")
    p.add_argument("--version", action="version", version=f"loadwatch {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("check", help="check a design spec and report every problem")
    _add_spec_arguments(c, optional=True)

    y = sub.add_parser("synthesize", help="LMI synthesis of the gain-scheduled PI observer")
    _add_spec_arguments(y, optional=True)
    y.add_argument("--out", metavar="DIR", help="output directory (default ./loadwatch-out/<spec name>)")
    y.add_argument("--workers", type=int, metavar="N", help="solver processes (default: the spec's)")
    y.add_argument("--dask-scheduler", metavar="ADDRESS",
                   help="solve and verify the cells on a Dask cluster (tcp://host:8786)")
    y.add_argument("--quiet", action="store_true", help="no progress bar")

    v = sub.add_parser("validate", help="simulate every scenario and score the detectors")
    _add_spec_arguments(v, optional=True)
    v.add_argument("--out", metavar="DIR", help="output directory (default ./loadwatch-out/<spec name>)")
    v.add_argument("--gains", metavar="FILE",
                   help="PI observer gains (default: DIR/gains.json if present)")
    v.add_argument("--campaign", action="store_true", help="then run the spec's Monte Carlo campaign")
    _add_campaign_arguments(v)
    v.add_argument("--quiet", action="store_true", help="no progress bar")

    ln = sub.add_parser("learn", help="learn threshold scales from healthy training runs into "
                                      "DIR/gains.json (the spec's campaign.learned_thresholds)")
    _add_spec_arguments(ln, optional=True)
    ln.add_argument("--out", metavar="DIR", help="the synthesis's directory (default "
                                                 "./loadwatch-out/<spec name>)")
    _add_campaign_arguments(ln)
    ln.add_argument("--quiet", action="store_true", help="no progress bar")

    r = sub.add_parser("run", help="check, synthesize, validate, campaign and report, in that order")
    _add_spec_arguments(r, optional=True)
    r.add_argument("--out", metavar="DIR", help="output directory (default ./loadwatch-out/<spec name>)")
    _add_campaign_arguments(r)
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    s = sub.add_parser("simulate", help="simulate one scenario and write it as a robot log (CSV or Parquet)")
    _add_spec_arguments(s, optional=True)
    s.add_argument("--scenario", metavar="NAME", help="the spec's scenario (default: its first)")
    s.add_argument("--controller", choices=("pd", "pid"), help="controller variant (default: the spec's first)")
    s.add_argument("--log", metavar="FILE", required=True,
                   help="the log to write: FILE.csv or FILE.parquet (README: the log format)")

    rp = sub.add_parser("replay", help="replay a robot log through the designed monitors")
    rp.add_argument("log", metavar="LOG", help="the log: .csv, .parquet or a ROS 2 bag's folder "
                    "(README: Robot logs)")
    _add_spec_arguments(rp, optional=True)
    rp.add_argument("--gains", metavar="FILE", required=True, help="the gains file the monitors run")
    rp.add_argument("--out", metavar="DIR", required=True, help="where replay.json and figures go")
    _add_log_arguments(rp, "q1_rad=pos_0", "qdd_d=/ref_acc, tau_pid=/pid")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")

    ex = sub.add_parser("experiment", help="write the friction identification experiment: "
                        "constant-speed sweeps at several payloads, as a spec the robot runs")
    _add_spec_arguments(ex, optional=True)
    ex.add_argument("--out", metavar="FILE.yaml", required=True, help="the experiment spec to write")
    ex.add_argument("--load-scales", default="0.5,0.75,1", metavar="S,S,...",
                    help="payloads as multiples of the nominal loads, one scenario each, below the "
                         "overload thresholds (default 0.5,0.75,1)")
    ex.add_argument("--levels", type=int, default=9, metavar="N", help="speed levels per joint (default 9)")
    ex.add_argument("--hold", type=float, default=1.2, metavar="SECONDS",
                    help="time each speed is held per direction (default 1.2 s)")
    ex.add_argument("--seed", type=int, metavar="N", help="the experiment's simulation seed")

    idf = sub.add_parser("identify", help="fit the load-dependent friction law (eqs 6-8) to logged "
                         "constant-speed segments; write the identified spec")
    idf.add_argument("logs", nargs="+", metavar="LOG", help="logs of the experiment (.csv or .parquet)")
    idf.add_argument("--spec", metavar="FILE", help="the robot's design spec (its rigid-body model "
                     "and prior friction); default: the built-in paper-2dof example")
    idf.add_argument("--example", metavar="NAME", help="use a built-in example: " + ", ".join(example_names()))
    idf.add_argument("--out", metavar="FRAGMENT.yaml", required=True,
                     help="the identified spec to write; its .identification.json and .residuals.png beside it")
    idf.add_argument("--torque", choices=("tau", "tau_motor"),
                     help="torque column (default: tau_motor where every log has it, else tau)")
    _add_log_arguments(idf, "load1_Nm=payload_0", "load=/payload, tau=/cmd_torque")

    x = sub.add_parser("export-c", help="write a dependency-free C99 observer for DIR/gains.json")
    x.add_argument("dir", metavar="DIR", help="a directory with gains.json")
    x.add_argument("--out", metavar="OUTDIR", required=True, help="where observer.h and observer.c go")

    rep = sub.add_parser("report", help="render DIR/report.html and DIR/report.md from the records")
    rep.add_argument("dir", metavar="DIR", help="a directory with design.json, sim.json or campaign.json")

    e = sub.add_parser("examples", help="list the built-in example specs, or print one")
    e.add_argument("--show", metavar="NAME", help="print the YAML of example NAME")

    sub.add_parser("schema", help="print the JSON Schema of a spec file (for editors and tools)")
    return p


def _load(args: argparse.Namespace) -> DesignSpec:
    if args.spec and args.example:
        raise UsageError("give a spec file or --example, not both")
    if args.spec:
        return load_spec(args.spec)
    return load_spec(example=args.example or "paper-2dof")


def _out_dir(args: argparse.Namespace, spec: DesignSpec) -> Path:
    out = Path(args.out) if args.out else Path("loadwatch-out") / spec.name
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {str(out)!r} exists and is not a directory")
    return out


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value * 1e3:.0f} ms" if unit == "ms" else f"{value:.3g}"
    return str(value)


def _print_validation(record: dict[str, Any]) -> None:
    rows = [("scenario", "controller", "observer", "detected", "worst delay", "false alarms", "isolated", "result")]
    for r in record["runs"]:
        checks = {c["name"]: c for c in r["checks"]}
        det = checks.get("events_detected")
        iso = checks.get("isolation")
        delay = checks.get("detection_delay_s")
        rows.append(
            (
                r["scenario"],
                r["controller"],
                r["observer"] + (" (baseline)" if r.get("baseline") else ""),
                (f"{det['value']}/{det['limit']}" + (f" ({det['masked']} masked)" if det.get("masked") else ""))
                if det else "-",
                f"{_fmt(delay['value'], 'ms')} from {delay['measured_from']}" if delay else "-",
                "-" if r["diverged_at_s"] is not None else str(r["false_alarms"]),
                f"{iso['value']}/{iso['limit']}" if iso else "-",
                ("PASS" if r["passed"] else "FAIL")
                + (f" (diverged at {r['diverged_at_s']:.3f} s)" if r["diverged_at_s"] is not None else ""),
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for i, row in enumerate(rows):
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    print()
    for c in record["checks"]:
        if c["name"] == "closed_loop_finite":
            state = ("finite in every run" if c["passed"] else
                     f"diverged in {c['failed_runs']} of {c['runs']} judged runs, first at "
                     f"{c['worst']:.3f} s")
            print(f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {state} ({c['source']})")
            continue
        worst = _fmt(c["worst"], "ms" if c["name"] == "detection_delay_s" else "")
        print(f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']}: worst {worst}, limit {_fmt(c['limit'], 'ms' if c['name'] == 'detection_delay_s' else '')} ({c['source']})")
    if record.get("baselines"):
        print(f"(baseline runs -- {', '.join(record['baselines'])} -- are scored but not in the verdict)")
    print(f"\n{'PASS' if record['passed'] else 'FAIL'}: {record['spec_name']} (spec {record['spec_sha256'][:12]})")


def _cmd_check(args: argparse.Namespace) -> int:
    spec = _load(args)
    print(f"{spec.name}: valid (schema_version {spec.schema_version}, {spec.n_joints} joints, "
          f"{len(spec.simulation.scenarios)} scenarios, sha256 {spec.sha256[:12]})")
    for w in spec_warnings(spec):
        print(f"warning: {w.path}: {w.received}: expected {w.expected}")
    return EXIT_OK


def _print_synthesis(record: dict[str, Any]) -> None:
    summ = record["summary"]
    st = summ["statuses"]
    rng = summ["objective_range_Nm"]
    rows = [
        ("cells", str(summ["cells"])),
        ("distinct LMI problems", str(summ["unique_problems"])),
        ("verified", str(st.get("verified", 0))),
        ("infeasible", str(st.get("infeasible", 0))),
        ("solver errors", str(st.get("solver_error", 0))),
        ("failed verification", str(st.get("failed_verification", 0))),
        (f"{record['options']['formulation']} objective", "-" if rng is None else f"{rng[0]:.3g} - {rng[1]:.3g} Nm"),
        ("wall time", f"{record['footer']['wall_time_s']:.1f} s on {record['footer']['workers']} process(es)"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name.ljust(width)}  {value}")
    for c in record["cells"]:
        if c["status"] != "verified":
            print(f"  {c['key']}: {c['status']}: {c['diagnosis']}")


def _cmd_synthesize(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from design.pipeline import synthesize_design

    spec = _load(args)
    out = _out_dir(args, spec)
    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers: got {args.workers}; expected 0 (one per core) or more")
    outcome = synthesize_design(
        spec, out, workers=args.workers, dask_scheduler=args.dask_scheduler, show_progress=not args.quiet,
        command=shlex.join(["loadwatch", *argv]),
    )
    _print_synthesis(outcome.record)
    print(f"gains and design record in {out}")
    return EXIT_OK if outcome.feasible else EXIT_INFEASIBLE


def _print_comparison(record: dict[str, Any]) -> None:
    comp = record.get("observer_comparison") or []
    if len(comp) < 2:
        return
    print()
    print("observer  step delay from onset  from observable  noise (Nm)    bias (Nm)     "
          "false alarms  masked")
    print("          median / max           median / max     per joint     per joint")

    def pair(a: float | None, b: float | None) -> str:
        return f"{_fmt(a, 'ms')} / {_fmt(b, 'ms')}"

    def joints(values: list[float | None]) -> str:
        return ", ".join("-" if v is None else f"{v:.3g}" for v in values)

    for c in comp:
        if not c["runs"]:
            print(f"{c['observer']:<8}  - (every run diverged: nothing scored)")
            continue
        print(f"{c['observer']:<8}  "
              f"{pair(c['median_delay_from_onset_s'], c['max_delay_from_onset_s']):<21}  "
              f"{pair(c['median_delay_from_observable_s'], c['max_delay_from_observable_s']):<15}  "
              f"{joints(c['estimate_noise_std_Nm']):<12}  {joints(c['estimate_bias_rms_Nm']):<12}  "
              f"{c['false_alarms']:<12}  {c['masked']}"
              + (f"  ({c['diverged_runs']} diverged runs left out)" if c["diverged_runs"] else ""))


def _check_workers(args: argparse.Namespace) -> None:
    if getattr(args, "workers", None) is not None and args.workers < 0:
        raise UsageError(f"--workers: got {args.workers}; expected 0 (one per core) or more")


def _print_campaign(record: dict[str, Any]) -> None:
    print(f"\ncampaign: {record['runs']} runs ({record['healthy_runs']} healthy), "
          f"false-alarm target {record['false_alarm_target']:g}")
    if record["diverged"]["runs"]:
        print(f"  FAIL: the closed loop diverged in {record['diverged']['runs']} runs (first at "
              f"{record['diverged']['first_s']:.3f} s; runs {record['diverged']['indices']}); "
              "they are scored nowhere")
    for name, o in sorted(record["observers"].items()):
        td = o["threshold_design"]
        scales = ", ".join("-" if s is None else f"{s:.3g}" for s in td["scale_per_joint"])
        kinds = "; ".join(f"{k}: detected {v['detection_rate']:.2f}, isolated {v['isolation_rate']:.2f}"
                          for k, v in sorted(td["by_kind"].items()))
        print(f"  {name}: threshold scale per joint {scales}; {kinds}")
    for other, d in record.get("dominance", {}).items():
        print(f"  PI ROC dominates the {other}'s" if d["dominates"]
              else f"  PI ROC below the {other}'s at false-alarm rates {d['false_alarm_levels_where_not']}")


def _cmd_validate(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from design.pipeline import campaign_stage, find_gains, validate  # heavy: only when needed

    spec = _load(args)
    out = _out_dir(args, spec)
    _check_workers(args)
    if args.campaign and spec.campaign is None:
        raise UsageError(f"--campaign: {spec.name} has no 'campaign' section")
    gains = find_gains(out, Path(args.gains) if args.gains else None)
    outcome = validate(
        spec, out, gains=gains, show_progress=not args.quiet,
        command=shlex.join(["loadwatch", *argv]),
    )
    _print_validation(outcome.record)
    _print_comparison(outcome.record)
    campaign_diverged = False
    if args.campaign:
        camp = campaign_stage(spec, out, gains=gains, workers=args.workers or 0,
                              dask_scheduler=args.dask_scheduler, resume=args.resume,
                              show_progress=not args.quiet)
        if camp.completed == camp.total:
            _print_campaign(camp.record)
            campaign_diverged = bool(camp.record["diverged"]["runs"])
    print(f"records and figures in {out}")
    return EXIT_OK if outcome.passed and not campaign_diverged else EXIT_FAILED


def _cmd_learn(args: argparse.Namespace) -> int:
    from design.pipeline import find_gains, learn_thresholds

    spec = _load(args)
    out = _out_dir(args, spec)
    _check_workers(args)
    if spec.campaign is None or spec.campaign.learned_thresholds is None:
        raise UsageError(f"{spec.name}: the spec has no campaign.learned_thresholds section")
    gains = find_gains(out, None, relearning=True)
    if gains is None:
        raise UsageError(f"{out}: no gains.json; run loadwatch synthesize first")
    _, _, fits = learn_thresholds(spec, out, gains=gains, workers=args.workers or 0,
                                  dask_scheduler=args.dask_scheduler, resume=args.resume,
                                  show_progress=not args.quiet)
    for name, joints in sorted(fits.items()):
        text = "; ".join(f"joint {j + 1}: {f['scale_min']:.3g}-{f['scale_max']:.3g} "
                         f"(constant {f['pooled_scale']:.3g})" for j, f in enumerate(joints)
                         if f["scale_min"] is not None)
        print(f"  {name}: scales {text}")
    print(f"learned thresholds in {out / 'gains.json'}")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from design.pipeline import run_all

    spec = _load(args)
    out = _out_dir(args, spec)
    _check_workers(args)
    outcome = run_all(
        spec, out, workers=args.workers, dask_scheduler=args.dask_scheduler, resume=args.resume,
        show_progress=not args.quiet, command=shlex.join(["loadwatch", *argv]),
    )
    for stage, state in outcome.stages.items():
        print(f"{stage:<10}  {state}")
    verdict = {EXIT_OK: "PASS", EXIT_FAILED: "FAIL (a check failed)",
               EXIT_INFEASIBLE: "FAIL (infeasible design)"}[outcome.exit_code]
    print(f"{verdict}: {spec.name}; report in {out / 'report.html'}")
    return outcome.exit_code


def _cmd_simulate(args: argparse.Namespace) -> int:
    from design.pipeline import simulate_to_log

    spec = _load(args)
    path, result = simulate_to_log(spec, args.log, args.scenario, args.controller)
    print(f"wrote {path}: {result.t.size} samples of {result.scenario.name} / {result.controller} "
          f"({spec.n_joints} joints, {len(result.scenario.faults)} faults)")
    return EXIT_OK


def _pairs(values: list[str], option: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for v in values:
        key, sep, value = v.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise UsageError(f"{option}: {v!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def _cmd_replay(args: argparse.Namespace) -> int:
    from design.pipeline import find_gains, replay_stage

    spec = _load(args)
    options = _log_options(args)
    gains = find_gains(Path(args.out), Path(args.gains))
    assert gains is not None
    outcome = replay_stage(spec, Path(args.log), Path(args.out), gains=gains, **options,
                           show_progress=not args.quiet)
    rec = outcome.record
    log = rec["log"]
    print(f"{log['file']}: {log['rows']} rows, {log['duration_s']:.6g} s, {log['segments']} segment(s), "
          f"{len(log['flags'])} flag(s)")
    for name, m in rec["monitors"].items():
        print(f"  {name}{' (baseline)' if m['baseline'] else ''}: {len(m['alarms'])} alarm(s), "
              f"{m['rejected_samples']} sample(s) rejected")
    if rec["scores"] and rec["scores"].get("scored"):
        for name in rec["observers"]:
            sc = rec["scores"][name]
            found = sum(e["status"] == "detected" for e in sc["events"])
            print(f"  {name} against the log's ground truth: {found}/{len(sc['events'])} events "
                  f"detected, {sc['false_alarms']} false alarm(s)")
    print(f"replay.json and figures in {args.out}")
    return EXIT_OK


def _scales(values: list[str]) -> dict[str, float]:
    scale = {}
    for key, value in _pairs(values, "--scale").items():
        try:
            scale[key] = float(value)
        except ValueError:
            raise UsageError(f"--scale: {key}={value!r}: expected a number") from None
    return scale


def _cmd_experiment(args: argparse.Namespace) -> int:
    from design.pipeline import write_experiment

    spec = _load(args)
    try:
        scales = tuple(float(x) for x in args.load_scales.split(","))
    except ValueError:
        raise UsageError(f"--load-scales: {args.load_scales!r}: expected numbers separated by commas") from None
    plan = write_experiment(spec, args.spec, Path(args.out), load_scales=scales, levels=args.levels,
                            hold_s=args.hold, seed=args.seed)
    print(f"wrote {args.out}: {len(plan.scenario_names)} runs of {plan.duration_s:g} s "
          f"({', '.join(plan.scenario_names)}), {plan.speeds_rad_s.shape[0]} speeds per joint "
          "in both directions")
    for j in range(plan.speeds_rad_s.shape[1]):
        v = plan.speeds_rad_s[:, j]
        print(f"  joint {j + 1}: {v.min():.3g} to {v.max():.3g} rad/s, at most "
              f"{plan.excursion_rad[j]:.3g} rad from its start")
    print("run each scenario on the robot, or: loadwatch simulate "
          f"{shlex.quote(args.out)} --scenario {plan.scenario_names[0]} --log {plan.scenario_names[0]}.csv")
    return EXIT_OK


def _cmd_identify(args: argparse.Namespace) -> int:
    from design.pipeline import identify_friction

    spec = _load(args)
    outcome = identify_friction(spec, args.spec, [Path(p) for p in args.logs], Path(args.out),
                                torque=args.torque, **_log_options(args))
    fit = outcome.fit
    print(f"{len(fit.segments)} constant-speed segments in {len(fit.logs)} log(s); torque column "
          f"{fit.torque}")
    for jf in fit.joints:
        names = list(jf.estimate)
        pairs = [(abs(jf.correlation[a, b]), names[a], names[b], jf.correlation[a, b])
                 for a in range(len(names)) for b in range(a + 1, len(names))]
        _, first, second, rho = max(pairs)
        print(f"joint {jf.joint}: {jf.points} points, residual RMS {jf.residual_rms_Nm:.3g} Nm, "
              f"strongest correlation {first} / {second} {rho:+.2f}")
        for name in jf.estimate:
            lo, hi = jf.interval[name]
            print(f"  {name:<11} {jf.estimate[name]:>10.5g}  +- {jf.standard_error[name]:.2g}  "
                  f"95 % [{lo:.5g}, {hi:.5g}]" + ("  (at its bound)" if jf.at_bound[name] else ""))
    bounds = fit.model_error_bounds()
    print("model-error bounds from the intervals: "
          + ", ".join(f"{k} {v:.3g}" for k, v in sorted(bounds.items())))
    print("wrote " + ", ".join(str(f) for f in outcome.files))
    return EXIT_OK


def _cmd_export_c(args: argparse.Namespace) -> int:
    from design.codegen.c_export import export_c

    files = export_c(Path(args.dir), Path(args.out))
    print("wrote " + " and ".join(str(f) for f in files))
    return EXIT_OK


def _cmd_report(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from design.report.render import write_report

    run_dir = Path(args.dir)
    if not run_dir.is_dir():
        raise UsageError(f"{str(run_dir)!r} is not a directory")
    report, files = write_report(run_dir, command=shlex.join(["loadwatch", *argv]))
    verdict = ("PASS" if report.passed else "FAIL") if report.checked else "NO VERDICT (nothing checked)"
    print(f"{verdict}: {files[0]} and {files[1]} ({len(report.figures)} figures)")
    return EXIT_OK


def _cmd_schema() -> int:
    print(json.dumps(spec_json_schema(), indent=2, sort_keys=True))
    return EXIT_OK


def _cmd_examples(args: argparse.Namespace) -> int:
    if args.show:
        print(example_text(args.show), end="")
        return EXIT_OK
    for name in example_names():
        spec = load_spec(example=name)
        print(f"{name}: {' '.join(spec.description.split())}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``loadwatch`` command; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return int(exc.code or 0)
    try:
        if args.command == "check":
            return _cmd_check(args)
        if args.command == "synthesize":
            return _cmd_synthesize(args, argv)
        if args.command == "validate":
            return _cmd_validate(args, argv)
        if args.command == "run":
            return _cmd_run(args, argv)
        if args.command == "learn":
            return _cmd_learn(args)
        if args.command == "report":
            return _cmd_report(args, argv)
        if args.command == "replay":
            return _cmd_replay(args)
        if args.command == "simulate":
            return _cmd_simulate(args)
        if args.command == "experiment":
            return _cmd_experiment(args)
        if args.command == "identify":
            return _cmd_identify(args)
        if args.command == "export-c":
            return _cmd_export_c(args)
        if args.command == "examples":
            return _cmd_examples(args)
        if args.command == "schema":
            return _cmd_schema()
    except SpecError as exc:
        print(f"loadwatch: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (UsageError, ArtifactError, RecordError) as exc:
        print(f"loadwatch: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except FileNotFoundError as exc:
        print(f"loadwatch: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"loadwatch: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("loadwatch: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - a crash must not read as a verdict
        return _internal_error(exc, argv)
    raise AssertionError(args.command)


def _internal_error(exc: BaseException, argv: Sequence[str]) -> int:
    """One line on stderr; the traceback in a file for the bug report."""
    text = "".join(traceback.format_exception(exc))
    summary = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    try:
        fd, name = tempfile.mkstemp(prefix="loadwatch-crash-", suffix=".txt")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(f"loadwatch {__version__}\ncommand: {shlex.join(['loadwatch', *argv])}\n\n{text}")
        where = f"details in {name}"
    except OSError:
        where = "no file for the details could be written"
    print(f"loadwatch: internal error ({summary[:200]}); this is not a verdict on the design; "
          f"{where}", file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
