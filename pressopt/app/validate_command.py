"""``pressopt validate STUDY.toml [RECORDING]``: its arguments and its run."""

from __future__ import annotations

import sys
from pathlib import Path

from ..report.validation import write_validation_page
from ..validation.summary import format_summary, json_ready, study_validation


def cli_arguments(p) -> None:
    """Arguments of ``pressopt validate``."""
    p.add_argument("study", metavar="STUDY.toml", help="the study file (its baseline drive)")
    p.add_argument(
        "recording",
        metavar="RECORDING",
        nargs="?",
        default=None,
        help="a bench recording (.csv or .lvm); default the study's [validation] recording",
    )
    p.add_argument(
        "--counts-per-rev",
        type=float,
        default=None,
        help="encoder counts per crank revolution (else from the file header)",
    )
    p.add_argument(
        "--knots-per-rev",
        default=None,
        help="spline knots a revolution of the recovered crank motion (default "
        "auto: the smallest BIC of 4, 6, 8, 12, 16)",
    )
    p.add_argument(
        "--segment",
        type=int,
        default=None,
        help="read only this segment (1, 2, ...) of a multi-segment .lvm file",
    )
    p.add_argument(
        "--retime-gaps",
        action="store_true",
        default=None,
        help="a recording without a time column whose encoder jumps (lost "
        "samples): move the samples after each jump by the samples lost "
        "instead of refusing the file",
    )
    p.add_argument(
        "--motor-constant",
        type=float,
        default=None,
        metavar="N*m/A",
        help="crank torque per motor current [N*m/A] to compare a current channel "
        "with (default: the study's, else fitted)",
    )
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="fit e, l, sensor gain and zero, the encoder phase and (with a process "
        "load) the compliance of frame and drive (needs an encoder); with a "
        "torque channel also friction and flywheel",
    )
    p.add_argument(
        "--output",
        "-o",
        default=None,
        help="folder for validation.json and validation.html (default the study's)",
    )
    p.add_argument("--no-report", action="store_true", help="write no HTML page")


def cli_run(args) -> int:
    """``pressopt validate STUDY.toml [RECORDING]``: print the summary, write JSON and HTML."""
    import json

    from ..study import load_study

    study = load_study(args.study)
    res = study_validation(
        study,
        args.recording,
        args.counts_per_rev,
        args.knots_per_rev,
        True if args.calibrate else None,
        args.motor_constant,
        args.segment,
        args.retime_gaps,
    )
    press, rec = res["_press"], res["_recording"]
    print(format_summary(res))
    out = Path(args.output) if args.output else study.output_dir(None)
    out.mkdir(parents=True, exist_ok=True)
    plain = json_ready({k: v for k, v in res.items() if not k.startswith("_")})
    (out / "validation.json").write_text(json.dumps(plain, indent=1, allow_nan=False))
    written = [out / "validation.json"]
    if not args.no_report:
        written.append(write_validation_page(out / "validation.html", press, rec, res))
    print("wrote " + ", ".join(str(w) for w in written), file=sys.stderr)
    return 0
