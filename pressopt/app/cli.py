"""The ``pressopt`` command: from a study file to an answer.

::

    pressopt run studies/paper.toml     # baseline, optimum, Pareto front, sensitivity, report
    pressopt check studies/paper.toml          # validate the study only
    pressopt optimize studies/paper.toml --quiet
    pressopt pareto studies/paper.toml --workers 2 --resume

Every evaluation and optimisation goes into the results store of the output
folder (:mod:`pressopt.app.store`); ``--resume`` reuses each finished task, so an
interrupted run (Ctrl-C, a killed process) loses nothing it finished. Sweeps
(Pareto points, sensitivity re-solves) run on ``--workers N`` local processes or
on a Dask cluster (``--scheduler ADDRESS``) with the same results as a serial run:
every task is deterministic and starts from a point fixed before the sweep.

Exit codes: 0 success; 1 a solve failed (the optimum, or with ``--strict`` any
Pareto point or re-solve); 2 a usage or study error (the message names the file,
the key, the value and what is allowed); 3 the results store cannot be used
(damaged, or of another pressopt version: ``--fresh`` sets it aside); 4 another
pressopt process uses the output folder (``--wait`` waits for it); 130 interrupted
(Ctrl-C); 143 and 129 stopped by SIGTERM and SIGHUP, which are handled as Ctrl-C is
(128 + the signal's number).

The output folder holds one consistent set of result files with a ``manifest.json``
naming them (:mod:`pressopt.app.folder`); a failed run (exit 1) keeps the last complete
set and writes its own into ``failed/``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import FolderBusy, PressoptError, StoreError, StudyError
from ..study import Study, load_study
from ..units import to_si
from .console import Out, text_unit_scale
from .folder import KNOWN_OUTPUTS, OutputSet, read_manifest
from .outputs import constraint_table, pressopt_version, summary_table, write_outputs, write_report
from .runner import Runner, validation_first
from .tasks import run_task

__all__ = ["main", "build_parser", "COMMANDS"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_STORE = 3  # the results store cannot be used (damaged, another version): --fresh
EXIT_BUSY = 4  # another pressopt process holds the output folder: --wait


# ----- commands ----------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, sweeps: bool = True, fresh: bool = True) -> None:
    p.add_argument("study", metavar="STUDY.toml", help="the study file (schema: studies/README.md)")
    p.add_argument(
        "-o",
        "--output",
        metavar="DIR",
        help="output folder (default: the study's output.folder, else reports/<study name>)",
    )
    p.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bars or messages, only the summary and errors",
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="more detail in the progress messages: the study's variables and "
        "checks, and each task as it finishes (status, iterations, seconds; "
        "computed or reused)",
    )
    again = p.add_mutually_exclusive_group()
    again.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished tasks in DIR/results.sqlite (same study "
        "file) and compute only the missing ones (and damaged ones)",
    )
    if fresh:
        again.add_argument(
            "--fresh",
            action="store_true",
            help="set DIR/results.sqlite aside (as results.sqlite.old) and "
            "start a new store: for a damaged store or one of another "
            "pressopt version",
        )
    p.add_argument(
        "--wait",
        action="store_true",
        help="if another pressopt process uses DIR, wait for it to end (without "
        "--wait: say which process it is and exit 4)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="a value outside the plausible range of a press (pressopt."
        "plausibility) is a study error (exit 2), not a warning; and exit 1 "
        "if any solve failed (Pareto points, re-solves), not only the optimum",
    )
    if sweeps:
        p.add_argument(
            "-j",
            "--workers",
            type=_workers,
            default=1,
            metavar="N",
            help="local processes for the sweeps (Pareto points, sensitivity "
            "re-solves); 0 = one per CPU; default 1",
        )
        p.add_argument(
            "--scheduler",
            metavar="ADDRESS",
            help="run the sweeps on a Dask distributed cluster "
            "(e.g. tcp://10.0.0.5:8786; needs dask[distributed])",
        )


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {n}")
    return n if n > 0 else (os.cpu_count() or 1)


def _runner(args, compute: bool = True, validation: bool = False) -> Runner:
    """The study's runner; with ``validation`` (commands that write the report) the
    ``[validation]`` comparison comes first, so that a recording that cannot be used
    stops the command before anything is computed or written."""
    study = load_study(args.study)
    from ..study import check_parameters

    _plausible(study, Out(args.quiet, getattr(args, "verbose", False)), args.strict)
    checked, failure = validation_first(study, Out(args.quiet)) if validation else (None, None)
    out = study.output_dir(args.output)
    runner = Runner(
        study,
        out,
        resume=getattr(args, "resume", False),
        fresh=getattr(args, "fresh", False),
        wait=args.wait,
        workers=getattr(args, "workers", 1),
        scheduler=getattr(args, "scheduler", None),
        quiet=args.quiet,
        compute=compute,
        verbose=getattr(args, "verbose", False),
    )
    try:
        runner.results.validation = checked
        if failure is not None:
            runner.results.failures.append(failure)
        check_parameters(study, runner.problem)
    except BaseException:
        runner.close()
        raise
    return runner


def _plausible(study: Study, out: Out, strict: bool) -> None:
    """Warn about values no press has (:mod:`pressopt.design.plausibility`); ``--strict``: a
    study error."""
    from ..design.plausibility import check

    found = check(study, strict)
    for msg in found:
        out.warn(f"{msg} [--strict: an error]")
    free = [v for v in study.variables if not v.fixed]
    out.detail(
        f"study {study.name!r} (sha256 {study.hash[:12]}): {len(free)} free variables "
        + ", ".join(
            f"{v.name} in [{v.lower / text_unit_scale(v.unit):.6g}, "
            f"{v.upper / text_unit_scale(v.unit):.6g}] {v.unit}"
            for v in free
        )
        + (
            "; plausibility: "
            + (f"{len(found)} value(s) outside" if found else "every value inside")
            + " the ranges of a press "
            "(pressopt.design.plausibility)"
        )
    )


def _finish(
    runner: Runner,
    args,
    report: bool = True,
    need_front: bool = False,
    extra: Callable[[Path], tuple[list[Path], bool]] | None = None,
) -> int:
    """Write the command's result set (aside, then into place together: a run that
    failed leaves the last complete set and puts its own in ``failed/``), print the
    summary, and return the exit code. ``extra(folder)`` writes more files of the set
    (the servo profile's): their paths, and whether they succeeded."""
    R = runner.results
    outputs = OutputSet(runner.output)
    try:
        written: list[Path] = []
        report_failed = False
        if report:
            try:
                path = write_report(runner, outputs.dir)
            except Exception as exc:  # noqa: BLE001 - the results are written; say what failed
                runner.out.warn(
                    f"the HTML report failed ({type(exc).__name__}: {exc}); the "
                    "JSON and CSV results are written"
                )
                R.failures.append(f"report: {type(exc).__name__}: {exc}")
                report_failed, path = True, None
            if path is not None:
                written.append(path)
        extra_files, extra_ok = ([], True) if extra is None else extra(outputs.dir)
        written += write_outputs(runner, outputs.dir) + extra_files
        failed = (R.optimum is not None and not R.optimum.success) or report_failed
        failed = failed or not extra_ok
        if args.strict and R.failures:
            failed = True
        if need_front and (R.front is None or not np.any(R.front.success)):
            failed = True
        code = EXIT_FAILED if failed else EXIT_OK
        study = runner.study
        done = outputs.commit(
            complete=not failed,
            pressopt=pressopt_version(),
            command=f"pressopt {args.command}",
            study={
                "name": study.name,
                "file": str(study.path) if study.path else None,
                "hash": study.hash,
            },
            exit=code,
            failures=list(R.failures),
        )
    except BaseException:
        outputs.discard()
        raise
    runner.out.result(summary_table(runner))
    runner.out.result("")
    runner.out.result(constraint_table(runner))
    if R.front is not None:
        f = R.front
        ok = sum(len(m) for m, good in zip(f.members, f.success, strict=True) if good)
        msg = (
            f"Pareto front: {len(f)} distinct points from {f.n_solves} solves "
            f"({ok} converged), {int(np.sum(f.nondominated))} non-dominated"
        )
        try:
            msg += f", hypervolume {f.hypervolume():.4f} (normalised)"
        except Exception:  # noqa: BLE001
            pass
        runner.out.result(msg)
    active = [s for s in R.sensitivity or [] if s.active]
    if active:
        runner.out.result("active limits at the optimum (first-order prediction; re-solve):")
    for s in active:
        check = ""
        if getattr(s, "check", ""):  # the slope beside the curve's value at the move
            check = f"; {s.check}"
        elif s.resolved is not None:
            check = (
                f"; re-solve {s.resolved:+.4g}"
                + (f", agreement {100 * s.agreement:.2g} %" if s.agreement is not None else "")
                + ("" if s.resolved_success else " (re-solve failed)")
            )
        runner.out.result(f"  {s.sentence}{check}")
    for fl in R.failures:
        runner.out.warn(f"failed: {fl}")
    runner.out.result(
        f"tasks: {runner.computed} computed, {runner.reused} reused from {runner.store.path}"
    )
    names = [p.name for p in written]
    runner.out.result("wrote " + ", ".join(str(done.folder / n) for n in names))
    if done.removed:
        runner.out.result(
            f"removed {', '.join(done.removed)} of the earlier results in "
            f"{done.folder} (not written by this command; `pressopt run "
            f"{study.path or 'STUDY.toml'} --resume -o {runner.output}` writes "
            "them again from the store)"
        )
    if failed:
        runner.out.warn(
            f"the run failed: its results are in {done.folder}{os.sep} "
            f"({', '.join(names)}); {_kept(runner.output)}"
        )
    return code


def _kept(folder: Path) -> str:
    """What a failed run left in place in ``folder``."""
    m = read_manifest(folder)
    if m is not None and m.get("complete"):
        return (
            f"{folder} keeps the last complete results (`{m.get('command', 'pressopt')}`, "
            f"finished {m.get('finished', '?')})"
        )
    if any((folder / n).exists() for n in KNOWN_OUTPUTS):
        return f"{folder} keeps its earlier results"
    return f"{folder} holds no complete results yet"


def cmd_check(args) -> int:
    study = load_study(args.study)
    _plausible(study, Out(args.quiet), args.strict)
    problem = study.problem()
    from ..study import check_parameters

    check_parameters(study, problem)
    if not args.quiet:
        free = [v for v in study.variables if not v.fixed]
        print(
            f"{args.study}: ok: study {study.name!r} (sha256 {study.hash[:12]}), "
            f"{len(study.stations)} station(s), {len(free)} free variable(s) "
            f"{[v.name for v in free]}, {len(problem.constraints)} enabled constraint(s) "
            f"{[c.kind for c in problem.constraints]}; output: {study.output_dir(None)}"
        )
    return EXIT_OK


def _parse_set(items: list[str] | None, study: Study, problem) -> np.ndarray | None:
    if not items:
        return None
    x = problem.space.vector(problem.base).copy()
    names = list(problem.space.names)
    known = study.drive.variables
    free = [k for k, f in known.items() if f[0] in names]
    ex, unit = free[0], known[free[0]][2]  # the example: a free variable at the baseline
    example = f'--set "{ex}={x[names.index(known[ex][0])] / text_unit_scale(unit):.6g} {unit}"'
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise StudyError(
                f"--set {item!r}: expected NAME=QUANTITY with NAME in {list(known)}, e.g. {example}"
            )
        fieldname = known[key][0]
        if fieldname not in names:
            raise StudyError(
                f"--set {item!r}: {key} is not a free design variable of the "
                f"study (free: {free}), e.g. {example}"
            )
        try:
            x[names.index(fieldname)] = to_si(value.strip(), known[key][1])
        except StudyError as exc:
            raise StudyError(f"--set {item!r}: {exc}") from None
    problem.space.check(x)
    return x


def cmd_evaluate(args) -> int:
    with _runner(args) as runner:
        runner.baseline()
        x = _parse_set(args.set, runner.study, runner.problem)
        if x is not None:
            rec = run_task(
                runner.text, runner.path, {"kind": "evaluate", "key": "design", "x": x.tolist()}
            )
            runner.store.put(rec)
            runner.results.optimum = rec
            runner.results.label = "design"
        return _finish(runner, args, report=False)


def cmd_optimize(args) -> int:
    with _runner(args) as runner:
        runner.baseline()
        runner.optimum()
        return _finish(runner, args, report=False)


def cmd_pareto(args) -> int:
    with _runner(args) as runner:
        runner.baseline()
        runner.optimum()
        runner.pareto()
        return _finish(runner, args, report=False, need_front=True)


def cmd_sensitivity(args) -> int:
    with _runner(args) as runner:
        runner.baseline()
        runner.optimum()
        runner.sensitivity()
        return _finish(runner, args, report=False)


def cmd_run(args) -> int:
    with _runner(args, validation=True) as runner:
        study = runner.study
        servo = None
        if study.servo is not None:  # a servo drive: checked before anything is computed
            from .servo_run import prepare

            servo = prepare(study)
        runner.baseline()
        runner.optimum()
        if study.pareto.enabled:
            runner.pareto()
        if study.sensitivity.enabled:
            runner.sensitivity()
        if servo is None:
            return _finish(runner, args, report=True)
        from . import servo_run  # the motion profile: its files in the same result set

        servo_run.solve(servo, runner)
        runner.results.servo = servo_run.summary(servo)

        def write_servo(folder: Path) -> tuple[list[Path], bool]:
            if not servo.result.feasible:
                runner.results.failures.append(f"servo: {servo.result.message}")
            return servo_run.write_outputs(servo, folder), servo.result.feasible

        code = _finish(runner, args, report=True, extra=write_servo)
        return max(code, servo_run.print_summary(servo, runner.out))


def cmd_report(args) -> int:
    """The report and result files from the store only (nothing is computed)."""
    with _runner(args, compute=False, validation=True) as runner:
        if "baseline" not in runner.store:
            raise StudyError(
                f"{runner.store.path}: no results of this study file (sha256 "
                f"{runner.study.hash[:12]}); run `pressopt run {args.study}` "
                "first"
            )
        runner.baseline()
        runner.optimum()
        st = runner.study
        if st.pareto.enabled and "pareto/anchors" in runner.store:
            runner.pareto()
        if st.sensitivity.enabled:
            runner.sensitivity()
        if any(k.startswith("explore/") for k in runner.store.keys()):
            runner.explore()  # the price curves of an earlier `pressopt explore`
        for mode, want in _stored_maps(runner).items():  # an earlier `explore --map`
            maps = runner.results.maps or []
            runner.results.maps = maps + (runner.maps(mode=mode, stored=want) or [])
        return _finish(runner, args, report=True)


def _stored_maps(runner: Runner) -> dict[str, list]:
    """The maps in the store, from their keys ``map/<u>,<v>/<mode>/<grid tag>/...``:
    ``{mode: [(names, ranges [SI], n)]}``."""
    out: dict[str, list] = {}
    for key in runner.store.keys():
        parts = key.split("/")
        if parts[0] != "map" or len(parts) < 5 or parts[4] not in ("column", "slice"):
            continue
        try:
            names = tuple(parts[1].split(","))
            tu, tv = parts[3].split("x")
            (u0, u1, n), (v0, v1, _) = tu.split(":"), tv.split(":")
            item = (names, [(float(u0), float(u1)), (float(v0), float(v1))], int(n))
        except ValueError:
            continue
        out.setdefault(parts[2], []).append(item)
    return out


def cmd_explore(args) -> int:
    """The whole study as ``run``, then the price curves of its limits (pressopt.analysis.explore)
    and the feasibility maps asked for (pressopt.analysis.feasibility)."""
    from ..analysis import explore as E
    from ..analysis import feasibility as FM

    with _runner(args, validation=True) as runner:
        extra = [E.LimitRange.parse(t) for t in args.limit or []]
        if args.points is not None:
            extra = [e if e.n else replace(e, n=args.points) for e in extra]
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, points=args.points)
            )
        if args.check_every is not None:
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, check_every=args.check_every)
            )
        runner.explore_limits(extra)  # a wrong name or range stops here, before any work
        maps = [FM.MapRange.parse(t) for t in args.map or []]
        if args.maps_only:
            if args.limit:
                raise StudyError("--maps-only draws the feasibility maps alone: leave out --limit")
            if not maps and not runner.study.explore.maps:
                maps = [FM.MapRange.parse("auto")]  # the two variables of largest effect
        if args.slice:
            runner.study = replace(
                runner.study, explore=replace(runner.study.explore, map_mode="slice")
            )
        for m in [*runner.study.explore.maps, *maps]:  # checked before any work too
            if m.names is not None:
                m.resolve(runner.problem, runner.study.start())
        study = runner.study
        runner.baseline()
        runner.optimum()
        alone = args.curves_only or args.maps_only
        if study.pareto.enabled and not alone:
            runner.pareto()
        if study.sensitivity.enabled and not alone:
            runner.sensitivity()
        if not args.maps_only:
            runner.explore(extra)
        runner.maps(maps)
        code = _finish(runner, args, report=True)
        return _explore_finish(runner, code)


def _explore_finish(runner: Runner, code: int) -> int:
    from ..analysis import explore as E

    R = runner.results
    if not R.explore and not R.maps:
        return EXIT_FAILED
    files = []
    if R.explore:  # a run of maps alone ([explore] active = false) has no curves
        files += E.write_outputs(runner.output, runner.problem, R.explore)
        runner.out.result("price curves (pressopt explore):")
        for curve, summary in R.explore:
            for line in E.summary_lines(curve, summary, R.optimum.nit):
                runner.out.result(line)
    if R.maps:
        from ..analysis import feasibility as FM

        files += FM.write_outputs(runner.output, runner.problem, R.maps)
        runner.out.result("feasibility maps (pressopt explore --map):")
        for fm in R.maps:
            for line in FM.summary_lines(runner.problem, fm):
                runner.out.result(line)
    runner.out.result("wrote " + ", ".join(str(p) for p in files))
    return code


def _add_explore(p):
    _common(p)
    p.add_argument(
        "--limit",
        action="append",
        metavar="NAME=LO:HI:N",
        help="explore this limit too, or over this range (repeatable): a "
        "constraint kind or <variable>_min/_max, the range in units "
        "(default half to twice the limit), e.g. "
        '--limit "stroke_tolerance=0.5 %%:3 %%:21" --limit omega_max',
    )
    p.add_argument(
        "--points",
        type=int,
        metavar="N",
        help="points of each curve (default [explore] points, 21)",
    )
    p.add_argument(
        "--check-every",
        type=int,
        metavar="K",
        dest="check_every",
        help="cold re-solves from three starts at every K-th point (0: none; "
        "default [explore] check_every, 5)",
    )
    only = p.add_mutually_exclusive_group()
    only.add_argument(
        "--curves-only",
        action="store_true",
        dest="curves_only",
        help="skip the Pareto front and the sensitivities (the curves and the report only)",
    )
    only.add_argument(
        "--maps-only",
        action="store_true",
        dest="maps_only",
        help="only the feasibility maps (those of --map and the study's [explore] maps; "
        "none named: the two variables of largest effect), no curves, front or "
        "sensitivities",
    )
    p.add_argument(
        "--map",
        action="append",
        nargs="?",
        const="auto",
        metavar="U,V[:N]",
        help="a feasibility map of two design variables (repeatable): f*, the "
        "feasible region and every limit's boundary over a grid through the "
        "optimum, the other variables re-optimised at each point; each "
        "variable optionally U=LO:HI (default its feasible extent and a quarter "
        "of it beyond each end a limit sets, within its bounds), N points a "
        "variable (default 15); --map alone: the two with the largest "
        "effect at the optimum, e.g. --map r,omega:11 "
        '--map "l=200 mm:400 mm,phi"',
    )
    p.add_argument(
        "--slice",
        action="store_true",
        help="maps as slices: the other variables kept at the optimum (one "
        "evaluation a point, no solves)",
    )


def _add_evaluate(p):
    _common(p, sweeps=False)
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=QUANTITY",
        help="evaluate this design too, beside the baseline (repeatable), "
        'e.g. --set "r=48 mm" --set "phi=10 deg"',
    )


def _add_validate(p):
    from .validate_command import cli_arguments

    cli_arguments(p)


def cmd_validate(args) -> int:
    from .validate_command import cli_run

    return cli_run(args)


def _add_check(p):
    p.add_argument("study", metavar="STUDY.toml", help="the study file")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing when it is valid")
    p.add_argument(
        "--strict",
        action="store_true",
        help="a value outside the plausible range of a press is an error (exit 2)",
    )


#: sub-command -> (add_args, run, help)   (STYLE.md 6)
COMMANDS: dict[str, tuple[Callable, Callable[[argparse.Namespace], int], str]] = {
    "run": (
        _common,
        cmd_run,
        "the whole study: baseline, optimum, Pareto front, sensitivity, report",
    ),
    "evaluate": (
        _add_evaluate,
        cmd_evaluate,
        "evaluate the baseline (and designs given with --set)",
    ),
    "optimize": (
        lambda p: _common(p, sweeps=False),
        cmd_optimize,
        "optimise from the start design",
    ),
    "pareto": (_common, cmd_pareto, "optimum, then the Pareto front"),
    "sensitivity": (
        _common,
        cmd_sensitivity,
        "optimum, then constraint and parameter sensitivities, elasticities, screening",
    ),
    "report": (
        lambda p: _common(p, sweeps=False, fresh=False),
        cmd_report,
        "write the report and result files from stored results (computes nothing)",
    ),
    "explore": (
        _add_explore,
        cmd_explore,
        "the whole study, then the price curves of its limits (constraint explorer)",
    ),
    "check": (_add_check, cmd_check, "validate a study file and exit"),
    "validate": (
        _add_validate,
        cmd_validate,
        "compare a bench recording (.csv, .lvm) with the study's baseline drive",
    ),
}

EPILOG = """\
exit codes:
  0    success
  1    a solve failed (the optimum; with --strict also any Pareto point or re-solve),
       or the HTML report failed: this run's files are in DIR/failed/, and DIR keeps
       the last complete results
  2    usage or study error (the message names the file, key, value and what is allowed)
  3    the results store cannot be used: damaged, not a store, or of another pressopt
       version (rerun with --fresh to set it aside, or use another -o folder)
  4    another pressopt process uses the output folder (the message names it; --wait)
  130  interrupted (finished tasks are kept: rerun with --resume)
  143  stopped by SIGTERM (129: SIGHUP), as by Ctrl-C

examples:
  pressopt check studies/paper.toml
  pressopt run studies/paper.toml                # writes reports/paper/report.html
  pressopt run studies/paper.toml --workers 2 --resume
  pressopt evaluate studies/paper.toml --set "r=48 mm" --set "l=240 mm"
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors: exit 2 with the usage line
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"pressopt: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``pressopt`` argument parser: ``--version`` and one subcommand per :data:`COMMANDS`
    entry, each with its handler as ``run``."""
    parser = _Parser(
        prog="pressopt",
        description="Design optimisation of mechanical press drives from a TOML study file:\n"
        "baseline evaluation, optimisation, Pareto front, sensitivity and an HTML\n"
        "report, with a results store that resumes. Study schema: "
        "studies/README.md.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"pressopt {pressopt_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (add_args, run, help_) in COMMANDS.items():
        p = sub.add_parser(
            name,
            help=help_,
            description=help_[0].upper() + help_[1:] + ".",
            epilog=EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        add_args(p)
        p.set_defaults(run=run)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread: handled exactly like Ctrl-C (a
    KeyboardInterrupt passes every ``except Exception``), so the workers stop and the
    store keeps what finished."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: signals that end a run cleanly, as Ctrl-C does
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


def _on_stop_signal(signum, frame):
    for s in STOP_SIGNALS:  # once: a repeated signal must not break off the cleanup
        signal.signal(s, signal.SIG_IGN)
    raise Terminated(signum)


def _catch_stop_signals() -> dict:
    """Handle SIGTERM and SIGHUP like Ctrl-C; the previous handlers, to restore."""
    saved = {}
    try:
        for s in STOP_SIGNALS:
            saved[s] = signal.signal(s, _on_stop_signal)
    except ValueError:  # not the main thread (main() called from a thread): leave them
        pass
    return saved


def main(argv: Iterable[str] | None = None) -> int:
    """Entry point of the ``pressopt`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    saved = _catch_stop_signals()
    try:
        return _main(args)
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


def _main(args) -> int:
    try:
        code = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:  # `pressopt ... | head`: the reader has what it wanted
        _quiet_stdout()
        return EXIT_OK
    except StudyError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except StoreError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_STORE
    except FolderBusy as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_BUSY
    except PressoptError as exc:
        print(f"pressopt: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # an output folder that cannot be written, a full disk
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"pressopt: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated as exc:
        name = signal.Signals(exc.signum).name
        print(
            f"\npressopt: stopped by {name}; the finished tasks are stored: rerun with "
            "--resume to continue",
            file=sys.stderr,
        )
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(
            "\npressopt: interrupted; the finished tasks are stored: rerun with --resume "
            "to continue",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED


def _quiet_stdout() -> None:
    """Point stdout at the null device after its reader went away (the recipe of the
    Python docs, "Note on SIGPIPE"), so the interpreter's final flush of what is still
    buffered does not fail again with "Exception ignored ... BrokenPipeError"."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout is no file (captured, closed)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
