"""Validation against measurements: read a test-bench recording, align it with the model,
compare cycle by cycle, analyse the spectrum and calibrate a few parameters.

The source study validated its model on a bench (a linear potentiometer on the slide, a
piezoelectric accelerometer, an NI USB-6009 board, LabVIEW) and reports "deviations below
5 %". This module makes that claim checkable for any drive pressopt models:

- :func:`read_recording` reads CSV and the text LabVIEW measurement format (``.lvm``) into a
  :class:`Recording` (SI channels, sampling rate, the file's metadata).
- :func:`crank_motion` recovers the crank angle from TDC and the crank speed over time, from
  an encoder channel or, without one, from the displacement signal itself (dead-centre events,
  then a smooth phase fitted to the model's ``s(theta)``), so a speed that fluctuates within
  the cycle is followed; its ``offset`` is the phase between recording and model.
- :func:`compare` resamples the measured signals to crank angle and sets them beside the model
  of the same drive at the measured speed, ``v = s' theta_dot``,
  ``a = s'' theta_dot^2 + s' theta_ddot`` (geometric derivatives, MODEL.md), cycle by cycle.
- :func:`spectrum` gives the order spectrum (harmonics of the crank frequency, measured and
  model), the Welch spectrum of the signal and of its residual, and the dominant frequencies:
  what lies between the harmonics is vibration the rigid model does not contain.
- :func:`calibrate` fits the offset, rod length, sensor gain and offset, the encoder phase
  and the compliance of frame and drive (the slide stopping short under the load
  :func:`slide_load`) by least squares, with confidence intervals from
  ``(J^T J)^-1 sigma^2``; :func:`calibrate_torque` fits a friction factor, the flywheel
  inertia and the torque sensor's zero to a crank torque channel;
  :func:`compare_current` sets a motor current beside the model's crank torque through a
  motor constant (given, or fitted with the no-load current).
- :func:`synthetic_recording` makes recordings from the model with known sensors, speed
  fluctuation, a structural mode, a stiffness and a motor current (the tests and
  ``studies/recordings/make_bench.py``); :func:`validate` runs everything for
  ``pressopt validate STUDY.toml [RECORDING]`` and :func:`study_validation` for the study
  report's validation section (the study's ``[validation]`` table).
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy  # its submodules load on first use (scipy's lazy loading)

from ._typing import Array
from .errors import StudyError
from .units import TWO_PI, UNITS, G

__all__ = [
    "RecordingError",
    "Recording",
    "read_recording",
    "write_csv",
    "write_lvm",
    "CrankMotion",
    "crank_motion",
    "SignalComparison",
    "compare",
    "model_signals",
    "Spectrum",
    "spectrum",
    "model_harmonics",
    "Calibration",
    "calibrate",
    "calibrate_torque",
    "Truth",
    "synthetic_recording",
    "compare_current",
    "slide_load",
    "stiffness_interval",
    "study_validation",
    "figure_list",
    "angle_jumps",
    "displacement_jumps",
]

GAP_FACTOR = 1.5  # a time step longer than 1.5 x the median step is a gap in the recording
#: a recording timed by its sampling rate alone (no time column) shows lost samples only in
#: its signals: a crank angle step larger than JUMP_FACTOR x the local step, plus what the
#: sensor's resolution and noise allow, is a jump (the local step: the neighbouring steps)
JUMP_FACTOR = 2.0
JUMP_WINDOW = 101  # samples around a step that give the local step


class RecordingError(StudyError):
    """A recording file is not what it claims (the message names the file and the line)."""


# ----- channels and units ---------------------------------------------------------------------
#: quantity -> (SI dimension, name patterns); the first match of a column name wins
QUANTITIES: dict[str, tuple[str, tuple[str, ...]]] = {
    "time": ("s", (r"^x_value$", r"^time", r"^t$", r"zeit")),
    "encoder": ("count", (r"encoder", r"pulse", r"count", r"incr")),
    "angle": ("rad", (r"angle", r"crank", r"^theta", r"^psi", r"winkel")),
    "displacement": (
        "m",
        (
            r"displacement",
            r"position",
            r"stroke",
            r"^s$",
            r"slide",
            r"potent",
            r"weg",
            r"travel",
            r"height",
        ),
    ),
    "acceleration": ("m/s^2", (r"accel", r"^a$", r"vibration", r"beschl")),
    "current": ("A", (r"current", r"^i$", r"strom")),
    "torque": ("N*m", (r"torque", r"moment", r"^t_?m$")),
}

#: units of the recording channels beyond pressopt.units (and "g" as gravity, not gram)
_EXTRA = {
    "m/s^2": {"g": G, "mm/s^2": 1e-3, "m/s2": 1.0, "m/s²": 1.0},
    "A": {"A": 1.0, "mA": 1e-3, "kA": 1e3},
    "count": {"count": 1.0, "counts": 1.0, "pulse": 1.0, "pulses": 1.0, "1": 1.0, "-": 1.0},
    "rad": {"rev": TWO_PI, "°": math.pi / 180.0},
    "m": {"µm": 1e-6},
    "s": {"us": 1e-6, "µs": 1e-6, "min": 60.0},
}


def unit_scale(unit: str, dimension: str) -> float | None:
    """The factor from ``unit`` to SI for a channel of ``dimension``, or ``None``."""
    unit = unit.strip()
    extra = _EXTRA.get(dimension, {})
    if unit in extra:
        return extra[unit]
    if unit in UNITS and UNITS[unit][1] == dimension:
        return UNITS[unit][0]
    return None


def known_units(dimension: str) -> list[str]:
    own = {u for u, (_, d) in UNITS.items() if d == dimension}
    return sorted(own | set(_EXTRA.get(dimension, {})))


_NAME_UNIT = re.compile(r"^\s*(?P<name>.*?)\s*(?:[\[(](?P<unit>[^\])]*)[\])])?\s*$")


def _split_name(text: str) -> tuple[str, str | None]:
    """``"displacement [mm]"`` -> ``("displacement", "mm")``."""
    m = _NAME_UNIT.match(text)
    unit = m.group("unit")
    return m.group("name"), (unit.strip() if unit is not None else None)


def _quantity(name: str) -> str | None:
    low = name.strip().lower()
    for q, (_, pats) in QUANTITIES.items():
        if any(re.search(p, low) for p in pats):
            return q
    return None


@dataclass
class Recording:
    """A bench recording in SI units (arrays of shape ``(n,)``).

    ``angle`` is the crank angle channel as recorded (unwrapped) [rad], ``encoder`` the
    pulse count [1] with ``counts_per_rev``; channels that were not recorded are ``None``.
    ``channels`` holds every column in SI under its name as written in the file, ``units`` the
    unit each was written in, ``meta`` the header keys. ``gaps`` lists the lost samples of a
    recording without a time column that were re-timed (``read_recording(...,
    retime_gaps=True)``): ``(sample index after the gap, samples lost, its line)``.
    """

    path: str
    t: Array
    displacement: Array | None = None
    acceleration: Array | None = None
    angle: Array | None = None
    encoder: Array | None = None
    counts_per_rev: float | None = None
    current: Array | None = None
    torque: Array | None = None
    channels: dict[str, Array] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    gaps: list[tuple[int, int, int]] = field(default_factory=list)

    @property
    def dt(self) -> float:
        """Sampling interval, the median time step [s]."""
        return float(np.median(np.diff(self.t)))

    @property
    def fs(self) -> float:
        """Sampling rate [Hz]."""
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)


def _fail(path, line: int | None, msg: str):
    where = f"{path}, line {line}" if line is not None else str(path)
    raise RecordingError(f"{where}: {msg}")


def _number(text: str, path, line: int, col: str, decimal: str = ".") -> float:
    s = text.strip()
    if decimal != ".":
        s = s.replace(decimal, ".")
    try:
        v = float(s)
    except ValueError:
        _fail(path, line, f"column {col!r}: {text.strip()!r} is not a number")
    if not math.isfinite(v):
        _fail(path, line, f"column {col!r}: {text.strip()!r} is not a finite number")
    return v


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _meta_line(text: str) -> tuple[str, str] | None:
    """``# counts_per_rev = 2048`` or ``# sample_rate: 2 kHz`` -> (key, value)."""
    body = text.lstrip("#").strip()
    m = re.match(r"^([A-Za-z_][\w \-]*?)\s*[=:]\s*(.+)$", body)
    if not m:
        return None
    return m.group(1).strip().lower().replace(" ", "_").replace("-", "_"), m.group(2).strip()


def read_recording(
    path: str | Path,
    counts_per_rev: float | None = None,
    sample_rate: float | None = None,
    segment: int | None = None,
    retime_gaps: bool = False,
) -> Recording:
    """Read a bench recording from CSV or a LabVIEW text measurement file (``.lvm``).

    CSV: optional ``#`` comment lines (``# counts_per_rev = 2048``, ``# sample_rate = 2000``),
    one header row of channel names with units in brackets (``time [s], displacement [mm],
    acceleration [m/s^2], encoder [count]``) or a header row of names and a second row of
    units, then one row per sample (comma, semicolon or tab separated). LVM: the file header,
    the channel header ending with ``***End_of_Header***`` (``Delta_X``, ``X0`` and
    ``Y_Unit_Label`` rows are used), then the ``X_Value`` column heading row and the data.
    Without a time column the time is ``X0 + k Delta_X`` or ``k / sample_rate``, and samples
    lost on the way (a buffer overflow) would go unseen in the time: the encoder (or crank
    angle) is then checked for a step far larger than the steps around it, or, without one,
    the displacement for a step its neighbours do not explain.

    Parameters
    ----------
    path : str or Path
    counts_per_rev : float, optional
        Encoder counts per crank revolution (else from the header ``counts_per_rev``).
    sample_rate : float, optional
        Sampling rate [Hz] when the file has no time column and no ``Delta_X``.
    segment : int, optional
        Read only this segment (1, 2, ...) of a multi-segment ``.lvm`` file.
    retime_gaps : bool
        Samples lost from a recording without a time column: move the samples after each
        jump of the encoder (or crank angle) by the number lost, the jump over the local
        step (``Recording.gaps``), instead of refusing the file. Without an encoder or
        crank-angle channel the number lost is unknown and the file is refused anyway.

    Raises
    ------
    RecordingError
        Missing columns, non-numeric values, unknown units, non-monotonic time or a gap (a
        step longer than 1.5 x the median step; without a time column, a jump of the
        encoder, crank angle or displacement), each naming the file and the line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="replace")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = text.splitlines()
    if path.suffix.lower() == ".lvm" or (lines and lines[0].startswith("LabVIEW Measurement")):
        table = _parse_lvm(path, lines, segment)
    else:
        table = _parse_csv(path, lines)
    names, units, rows, first_line, meta, x0, dx, untimed = table
    return _build(
        path,
        names,
        units,
        rows,
        first_line,
        meta,
        x0,
        dx,
        counts_per_rev,
        sample_rate,
        untimed,
        retime_gaps,
    )


def _split(line: str, sep: str | None) -> list[str]:
    return [c.strip() for c in (line.split(sep) if sep else re.split(r"[,;\t]", line))]


def _parse_csv(path, lines):
    meta: dict[str, str] = {}
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        kv = _meta_line(lines[i]) if lines[i].strip() else None
        if kv:
            meta[kv[0]] = kv[1]
        i += 1
    if i == len(lines):
        _fail(path, None, "no header row (channel names) found")
    head = lines[i]
    sep = "\t" if "\t" in head else (";" if ";" in head and "," not in head else ",")
    cells = _split(head, sep)
    if all(_is_number(c) for c in cells if c):
        _fail(
            path,
            i + 1,
            "the first row holds numbers; expected a header row of channel "
            "names with units, e.g. 'time [s], displacement [mm]'",
        )
    names, units = zip(*(_split_name(c) for c in cells), strict=True)
    names, units = list(names), list(units)
    i += 1
    # a units row: no cell is a number, same number of cells
    if i < len(lines):
        nxt = _split(lines[i], sep)
        if len(nxt) == len(cells) and not any(_is_number(c) for c in nxt if c):
            units = [(u.strip("[]() ") or None) if u else units[k] for k, u in enumerate(nxt)]
            i += 1
    rows = [
        (k + 1, _split(lines[k], sep))
        for k in range(i, len(lines))
        if lines[k].strip() and not lines[k].lstrip().startswith("#")
    ]
    return names, units, rows, i + 1, meta, None, None, False


def _lvm_cells(line: str, sep: str) -> list[str]:
    return [c.strip() for c in line.split(sep)]


def _lvm_is_data(line: str, sep: str, decimal: str) -> bool:
    """A data row: its first cell is a number, or empty (``X_Columns = No``)."""
    first = _lvm_cells(line, sep)[0]
    return not first or _is_number(first.replace(decimal, "."))


def _parse_lvm(path, lines, segment: int | None = None):
    """The file header, then segments: a channel header ending with ``***End_of_Header***``,
    the ``X_Value`` heading row (repeated or not) and the data rows."""
    meta: dict[str, str] = {}
    ends = [k for k, ln in enumerate(lines) if ln.strip().startswith("***End_of_Header***")]
    if not ends:
        _fail(path, None, "LabVIEW measurement file without '***End_of_Header***'")
    for ln in lines[: ends[0]]:
        parts = ln.split("\t")
        if len(parts) >= 2:
            meta[parts[0].strip().lower()] = parts[1].strip()
    sep = "," if meta.get("separator", "tab").lower() == "comma" else "\t"
    decimal = meta.get("decimal_separator", ".") or "."
    if sep == "," and decimal == ",":
        _fail(path, None, "comma as both separator and decimal separator")
    # segments: (first line of the channel header, the line of its ***End_of_Header***)
    seg_ends = ends[1:] or ends[:1]
    segs = []
    start = ends[0] + 1 if len(ends) >= 2 else ends[0]
    for e in seg_ends:
        segs.append((start, e))
        k = e + 1
        while k < len(lines) and (
            not lines[k].strip()
            or lines[k].lstrip().startswith("X_Value")
            or _lvm_is_data(lines[k], sep, decimal)
        ):
            k += 1
        start = k
    names = units = heading = None
    out_rows: list[tuple[int, list[str]]] = []
    first_line = None
    first_chan: dict[str, list[str]] = {}
    untimed = False  # rows without X values (X_Columns = No): the time is X0 + k Delta_X
    prev_end = None  # (time of the last row, step, segment number) of the previous segment
    for number, (h0, h1) in enumerate(segs, start=1):
        chan: dict[str, list[str]] = {}
        for ln in lines[h0:h1]:
            parts = _lvm_cells(ln, sep)
            if parts and parts[0]:
                chan[parts[0].lower()] = parts[1:]
        k = h1 + 1
        while k < len(lines) and not lines[k].strip():
            k += 1
        head_line = k + 1
        if k < len(lines) and lines[k].lstrip().startswith("X_Value"):
            head = _lvm_cells(lines[k], sep)
            if head and head[-1].lower() == "comment":
                head = head[:-1]
            heading = tuple(map(list, zip(*(_split_name(c) for c in head), strict=True)))
            k += 1
        elif heading is None:
            _fail(
                path,
                k + 1 if k < len(lines) else None,
                f"expected the column heading row starting with 'X_Value', got "
                f"{lines[k][:60] if k < len(lines) else 'the end of the file'!r}",
            )
        seg_names, seg_units = list(heading[0]), list(heading[1])
        if segment is not None and number != segment:
            continue
        if names is not None and seg_names != names:
            _fail(
                path,
                head_line,
                f"segment {number} has the channels {seg_names[1:]}, "
                f"segment 1 has {names[1:]}: read one segment "
                f"(read_recording(..., segment=N), --segment N)",
            )
        if names is None:
            names, units = seg_names, seg_units
            units[0] = units[0] or "s"
            ylab = chan.get("y_unit_label")
            if ylab:
                for j, u in enumerate(ylab[: len(names) - 1]):
                    if u and units[j + 1] is None:
                        units[j + 1] = u
            xlab = chan.get("x_unit_label")
            if xlab and xlab[0]:
                units[0] = xlab[0] if xlab[0].lower() != "time" else "s"
            first_line, first_chan = k + 1, chan
        x0 = dx = None
        try:
            if chan.get("delta_x") and chan["delta_x"][0]:
                dx = float(chan["delta_x"][0].replace(decimal, "."))
            if chan.get("x0") and chan["x0"][0]:
                x0 = float(chan["x0"][0].replace(decimal, "."))
        except ValueError:
            _fail(
                path,
                h1 + 1,
                f"X0 or Delta_X in the channel header of segment {number} is not a number",
            )
        rows = []
        j = k
        while j < len(lines) and (not lines[j].strip() or _lvm_is_data(lines[j], sep, decimal)):
            if lines[j].strip():
                cells = _lvm_cells(lines[j], sep)[: len(names)]
                if decimal != ".":
                    cells = [c.replace(decimal, ".") for c in cells]
                rows.append((j + 1, cells))
            j += 1
        if j < len(lines) and number == len(segs):
            _fail(path, j + 1, f"not a data row: {lines[j][:60]!r}")
        # the time of rows without an X value: X0 + k Delta_X of this segment
        if rows and not rows[0][1][0]:
            if dx is None:
                if len(segs) > 1:
                    _fail(
                        path,
                        rows[0][0],
                        f"segment {number} has no X values and no Delta_X: the sampling is unknown",
                    )
            else:
                untimed = True
                for m, (_, cells) in enumerate(rows):
                    cells[0] = repr((x0 or 0.0) + m * dx)
        if rows and prev_end is not None and segment is None:
            t_first = float(rows[0][1][0]) if rows[0][1][0] else None
            t_last, step, pnum = prev_end
            if t_first is not None and step and not (0.5 * step < t_first - t_last < 1.5 * step):
                _fail(
                    path,
                    rows[0][0],
                    f"segment {number} starts at {t_first:.9g} s, not one "
                    f"step ({step:.6g} s) after segment {pnum} ends at "
                    f"{t_last:.9g} s: the segments are separate "
                    f"acquisitions; read one with read_recording(..., "
                    f"segment=N) or --segment N",
                )
        if rows and rows[-1][1][0]:
            step = dx
            if step is None and len(rows) > 1:
                step = float(rows[1][1][0]) - float(rows[0][1][0])
            prev_end = (float(rows[-1][1][0]), step, number)
        out_rows.extend(rows)
    if segment is not None and not 1 <= segment <= len(segs):
        _fail(path, None, f"segment {segment} asked for; the file has {len(segs)}")
    meta.update({f"lvm_{key}": "\t".join(v) for key, v in first_chan.items()})
    meta["lvm_segments"] = str(len(segs))
    if segment is not None:
        meta["lvm_segment"] = str(segment)
    return names, units, out_rows, first_line, meta, None, None, untimed


def _build(
    path,
    names,
    units,
    rows,
    first_line,
    meta,
    x0,
    dx,
    counts_per_rev,
    sample_rate,
    untimed=False,
    retime_gaps=False,
):
    if not rows:
        _fail(path, first_line, "no data rows")
    n_col = len(names)
    quantities = [_quantity(n) for n in names]
    time_cols = [j for j, q in enumerate(quantities) if q == "time"]
    # an X_Value column that LabVIEW left empty (X_Columns = No)
    if time_cols and all(len(c) <= time_cols[0] or not c[time_cols[0]] for _, c in rows):
        del_col = time_cols[0]
        quantities[del_col] = None
        names[del_col] = ""
        time_cols = []
    data = np.empty((len(rows), n_col))
    for r, (line, cells) in enumerate(rows):
        if len(cells) < n_col:
            missing = names[len(cells)] or f"#{len(cells) + 1}"
            if not all(not names[j] for j in range(len(cells), n_col)):
                _fail(
                    path,
                    line,
                    f"{len(cells)} values, expected {n_col}: column {missing!r} is missing",
                )
        for j in range(n_col):
            if not names[j]:
                data[r, j] = np.nan
                continue
            data[r, j] = _number(cells[j], path, line, names[j])
    lines_of = np.array([ln for ln, _ in rows])

    channels: dict[str, Array] = {}
    written: dict[str, str] = {}
    found: dict[str, Array] = {}
    for j, (name, unit, q) in enumerate(zip(names, units, quantities, strict=True)):
        if not name:
            continue
        if q is None:
            channels[name] = data[:, j]
            written[name] = unit or ""
            continue
        dim = QUANTITIES[q][0]
        if unit is None:
            if q == "encoder":
                unit = "count"
            else:
                _fail(
                    path,
                    first_line - 1,
                    f"column {name!r} ({q}) has no unit; write it as "
                    f"'{name} [{known_units(dim)[0]}]' with one of "
                    f"{known_units(dim)}",
                )
        scale = unit_scale(unit, dim)
        if scale is None:
            _fail(
                path,
                first_line - 1,
                f"unknown unit {unit!r} of column {name!r} ({q}); known: {known_units(dim)}",
            )
        values = data[:, j] * scale
        channels[name] = values
        written[name] = unit
        if q not in found:
            found[q] = values

    if "time" in found:
        t = found["time"]
    else:
        untimed = True
        rate = sample_rate
        if rate is None and "sample_rate" in meta:
            try:
                rate = float(meta["sample_rate"].split()[0])
            except ValueError:
                _fail(path, None, f"sample_rate = {meta['sample_rate']!r} is not a number")
        if dx is None and rate is None:
            _fail(
                path,
                first_line - 1,
                "no time column (e.g. 'time [s]'), no Delta_X and no "
                "sample_rate: the sampling is unknown",
            )
        step = dx if dx is not None else 1.0 / rate
        t = (x0 or 0.0) + step * np.arange(len(rows))
    if len(t) < 4:
        _fail(path, first_line, f"{len(t)} samples: too short a recording")
    steps = np.diff(t)
    if np.any(bad := steps <= 0):
        k = int(np.argmax(bad)) + 1
        _fail(
            path, int(lines_of[k]), f"time is not increasing: {t[k]:.9g} s after {t[k - 1]:.9g} s"
        )
    med = float(np.median(steps))
    if np.any(gap := steps > GAP_FACTOR * med):
        k = int(np.argmax(gap)) + 1
        _fail(
            path,
            int(lines_of[k]),
            f"gap in the recording: a time step of {steps[k - 1]:.6g} s "
            f"after {t[k - 1]:.9g} s, more than {GAP_FACTOR} x the "
            f"median step {med:.6g} s",
        )
    if not any(q in found for q in ("displacement", "acceleration", "angle", "encoder")):
        _fail(
            path,
            first_line - 1,
            f"no slide displacement, acceleration, crank angle or encoder "
            f"column among {[n for n in names if n]}",
        )
    cpr = counts_per_rev
    if cpr is None:
        for key in ("counts_per_rev", "counts_per_revolution", "encoder_counts", "cpr", "ppr"):
            if key in meta:
                try:
                    cpr = float(meta[key].split()[0])
                except ValueError:
                    _fail(path, None, f"{key} = {meta[key]!r} is not a number")
                break
    if "encoder" in found and cpr is None:
        header = (
            "" if path.suffix.lower() == ".lvm" else "a header line '# counts_per_rev = 2048', "
        )
        _fail(
            path,
            None,
            f"an encoder column needs the counts per revolution: give "
            f"{header}--counts-per-rev N on the command line, counts_per_rev = N "
            f"in the study's [validation] table or read_recording(..., "
            f"counts_per_rev=N)",
        )
    if cpr is not None and not cpr > 0:
        _fail(path, None, f"counts per revolution must be > 0, got {cpr:g}")
    gaps: list[tuple[int, int, int]] = []
    if untimed:
        t, gaps = _lost_samples(path, t, found, cpr, lines_of, retime_gaps)
    angle = found.get("angle")
    return Recording(
        path=str(path),
        t=t,
        displacement=found.get("displacement"),
        acceleration=found.get("acceleration"),
        angle=None if angle is None else np.unwrap(angle),
        encoder=found.get("encoder"),
        counts_per_rev=cpr,
        current=found.get("current"),
        torque=found.get("torque"),
        channels=channels,
        units=written,
        meta=meta,
        gaps=gaps,
    )


def angle_jumps(x: Array, period: float, floor: float | None = None) -> Array:
    """Steps of a crank angle channel far larger than the steps around it.

    ``x`` is an encoder count (``period`` its counts a revolution, for a counter that wraps)
    or an unwrapped angle [rad]. Returns ``(i, step from sample i to i + 1, local step)``
    rows, shape ``(n_jumps, 3)``, in the direction of rotation: a step is a jump when it
    departs from the local step (the median, then the mean without the jumps, of the
    ``JUMP_WINDOW`` steps around it) by more than ``JUMP_FACTOR`` local steps plus
    ``floor`` (default: 8 x the steps' robust scatter; an encoder's 3 counts cover its
    quantisation). A lost-sample gap of ``k`` samples is a step of about ``(k + 1)`` local
    steps; a gap of a whole revolution of a wrapping counter cannot be seen.
    """
    v = np.diff(np.unwrap(np.asarray(x, dtype=float), period=period))
    if v.sum() < 0:
        v = -v
    w = min(JUMP_WINDOW, len(v))
    local = scipy.ndimage.median_filter(v, size=w, mode="nearest")
    if floor is None:
        floor = 8.0 * 1.4826 * float(np.median(np.abs(v - local)))
    bad = np.abs(v - local) > JUMP_FACTOR * np.abs(local) + floor
    if bad.any():  # the local step without the jumps, for the number lost
        ok = (~bad).astype(float)
        num = scipy.ndimage.uniform_filter1d(v * ok, w, mode="nearest")
        den = scipy.ndimage.uniform_filter1d(ok, w, mode="nearest")
        local = np.where(den > 0, num / np.maximum(den, 1e-12), local)
        bad = np.abs(v - local) > JUMP_FACTOR * np.abs(local) + floor
    idx = np.nonzero(bad)[0]
    return np.column_stack([idx, v[idx], local[idx]])


def displacement_jumps(d: Array) -> Array:
    """Steps of a displacement signal that its neighbouring steps do not explain.

    A smooth signal's step is the mean of the steps either side of it; a gap of lost samples
    makes one step far larger, between two neighbours that agree with each other (a single
    bad sample, a spike, makes two large steps of opposite sign: no gap). A step is a jump
    when it departs from its neighbours' mean by more than half their size plus 10 x the
    robust scatter of that departure (or 4 sensor resolutions). Returns ``(i, step from
    sample i to i + 1, local step)`` rows, shape ``(n_jumps, 3)``. A gap across a dead
    centre, where the slide barely moves, may not show.
    """
    d = np.asarray(d, dtype=float)
    if len(d) < 8:
        return np.empty((0, 3))
    D = np.diff(d)
    prev, here, nxt = D[:-2], D[1:-1], D[2:]
    mean = 0.5 * (prev + nxt)
    dep = here - mean
    scatter = 1.4826 * float(np.median(np.abs(dep - np.median(dep))))
    nz = np.abs(D[D != 0])
    resolution = float(nz.min()) if nz.size else 0.0
    floor = max(10.0 * scatter, 4.0 * resolution)
    thr = floor + 0.5 * (np.abs(prev) + np.abs(nxt))
    bad = (np.abs(dep) > thr) & (np.abs(prev - nxt) < thr)
    idx = np.nonzero(bad)[0]
    return np.column_stack([idx + 1, here[idx], mean[idx]])


def _lost_samples(
    path, t: Array, found: dict[str, Array], cpr: float | None, lines_of: Array, retime: bool
) -> tuple[Array, list[tuple[int, int, int]]]:
    """Lost samples of a recording timed by its sampling rate alone: refused (naming the
    line, the sample index and the jump), or with ``retime`` the samples after each jump
    moved by the samples lost; returns the time and the gaps."""
    if "encoder" in found or "angle" in found:
        enc = "encoder" in found
        x = found["encoder"] if enc else found["angle"]
        jumps = angle_jumps(x, cpr if enc else TWO_PI, 3.0 if enc else None)
        what, unit, f = (
            ("encoder", "counts", 1.0) if enc else ("crank angle", "deg", 180.0 / math.pi)
        )
    else:
        if "displacement" not in found:
            return t, []
        jumps = displacement_jumps(found["displacement"])
        what, unit, f = "displacement", "mm", 1e3
    if not len(jumps):
        return t, []
    step = float(np.median(np.diff(t)))
    gaps = []
    for i, v, local in jumps:
        i = int(i)
        lost = int(round(v / local)) - 1 if local > 0 and what != "displacement" else None
        gaps.append((i + 1, lost, int(lines_of[i + 1])))
    i, v, local = jumps[0]
    i, (_, lost, line) = int(i), gaps[0]
    more = (
        f" (the first of {len(jumps)} such jumps, the others at lines "
        f"{', '.join(str(g[2]) for g in gaps[1:4])}{', ...' if len(gaps) > 4 else ''})"
        if len(jumps) > 1
        else ""
    )
    verb = "jumps" if what == "displacement" else "advances"
    head = (
        f"the {what} {verb} {f * v:.4g} {unit} from the sample before (sample index {i} to "
        f"{i + 1}) where it moves {f * abs(local):.3g} {unit} a sample{more}"
    )
    if what == "displacement":
        _fail(
            path,
            line,
            f"{head}: samples lost there (a buffer overflow?) or a sensor that "
            f"jumped, and the file has no time column to show a gap; re-timing "
            f"the samples after it needs an encoder or crank-angle channel (the "
            f"number lost): re-record, or cut the file before this line",
        )
    if any(g[1] is None or g[1] < 1 for g in gaps):
        bad = next(g for g in gaps if g[1] is None or g[1] < 1)
        _fail(
            path,
            bad[2],
            f"the {what} steps against the rotation or by less than a sample's "
            f"worth at a jump: a miscount, not lost samples; check the sensor",
        )
    if not retime:
        _fail(
            path,
            line,
            f"{head}: about {lost} samples are missing (a buffer overflow?), and "
            f"the file has no time column to show the gap; re-record, cut the file "
            f"before this line, or re-time the samples after each gap by the "
            f"{what} (--retime-gaps, retime_gaps = true in [validation], "
            f"read_recording(..., retime_gaps=True))",
        )
    t = t.copy()
    for k, lost, _ in gaps:
        t[k:] += lost * step
    return t, gaps


def write_csv(
    path: str | Path,
    t: Array,
    columns: dict[str, tuple[Array, str]],
    meta: dict[str, object] | None = None,
    digits: int = 6,
) -> Path:
    """Write a recording as CSV: ``columns`` maps a name to ``(SI values, unit written)``."""
    path = Path(path)
    out = [f"# {k} = {v}" for k, v in (meta or {}).items()]
    out.append(", ".join(["time [s]"] + [f"{n} [{u}]" for n, (_, u) in columns.items()]))
    dims = {n: QUANTITIES[_quantity(n)][0] if _quantity(n) else None for n in columns}
    cols = [np.asarray(t)]
    for n, (v, u) in columns.items():
        scale = unit_scale(u, dims[n]) if dims[n] else 1.0
        cols.append(np.asarray(v) / scale)
    fmt = ["%.9g"] + [f"%.{digits}g"] * len(columns)
    for row in np.column_stack(cols):
        out.append(",".join(f % x for f, x in zip(fmt, row, strict=True)))
    path.write_text("\n".join(out) + "\n")
    return path


def write_lvm(
    path: str | Path,
    t: Array,
    columns: dict[str, tuple[Array, str]],
    operator: str = "pressopt",
    digits: int = 6,
    segments: int = 1,
) -> Path:
    """Write a recording as a LabVIEW text measurement file (``.lvm``).

    ``columns`` maps a channel name to ``(SI values, unit written)``; the units go in the
    ``Y_Unit_Label`` row, the sampling in ``X0`` and ``Delta_X``, the time in ``X_Value``.
    ``segments > 1`` splits the samples into that many consecutive segments, each with its
    channel header and heading row (as LabVIEW writes a run of several acquisitions).
    """
    path = Path(path)
    n = len(columns)
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    rep = lambda v: "\t".join([v] * n)  # noqa: E731
    head = [
        "LabVIEW Measurement\t",
        "Writer_Version\t2",
        "Reader_Version\t2",
        "Separator\tTab",
        "Decimal_Separator\t.",
        "Multi_Headings\tNo",
        "X_Columns\tOne",
        "Time_Pref\tRelative",
        f"Operator\t{operator}",
        "***End_of_Header***\t",
        "",
    ]
    cols = [t]
    for name, (v, u) in columns.items():
        q = _quantity(name)
        scale = unit_scale(u, QUANTITIES[q][0]) if q else 1.0
        cols.append(np.asarray(v) / scale)
    table = np.column_stack(cols)
    fmt = ["%.9g"] + [f"%.{digits}g"] * n
    out = list(head)
    for part in np.array_split(np.arange(len(t)), segments):
        out += [
            f"Channels\t{n}\t",
            f"Samples\t{rep(str(len(part)))}\t",
            "Y_Unit_Label\t" + "\t".join(u for _, u in columns.values()) + "\t",
            f"X_Dimension\t{rep('Time')}\t",
            f"X0\t{rep(f'{t[part[0]]:.16E}')}\t",
            f"Delta_X\t{rep(f'{dt:.9g}')}\t",
            "***End_of_Header***\t" + "\t" * n,
            "X_Value\t" + "\t".join(columns) + "\tComment",
        ]
        out += ["\t".join(f % x for f, x in zip(fmt, row, strict=True)) for row in table[part]]
        out.append("")
    path.write_text("\n".join(out[:-1]) + "\n")
    return path


# ----- crank motion ---------------------------------------------------------------------------
@dataclass
class CrankMotion:
    """Crank angle from TDC over time, a cubic least-squares spline ``theta(t)`` [rad].

    ``source`` is ``"encoder"``, ``"angle"`` or ``"displacement"``; ``offset`` is the phase
    between recording and model [rad]: the model angle from TDC is ``theta_recorded -
    offset`` for an encoder or angle channel, and for a motion recovered from the
    displacement it is the crank angle from TDC at the first sample. ``gain`` and
    ``zero`` are the displacement sensor's gain [1] and zero [m] found on the way
    (``measured = gain * s + zero``), ``None`` when the displacement was not used.
    """

    spline: scipy.interpolate.BSpline
    t0: float
    t1: float
    source: str
    offset: float
    gain: float | None = None
    zero: float | None = None
    residual: float | None = None  # RMS of the displacement fit [m]
    angle_residual: float | None = None  # RMS of the spline fit to the recorded angle [rad]
    knots_per_rev: int = 12

    @property
    def fit_rms(self) -> float:
        """RMS residual of the fit that made ``theta(t)`` (angle [rad] or displacement [m])."""
        return self.angle_residual if self.source != "displacement" else self.residual

    def angle(self, t) -> Array:
        return self.spline(np.asarray(t, dtype=float))

    def speed(self, t) -> Array:
        """Crank speed ``theta_dot`` [rad/s]."""
        return self.spline.derivative(1)(np.asarray(t, dtype=float))

    def acceleration(self, t) -> Array:
        """Crank angular acceleration ``theta_ddot`` [rad/s^2]."""
        return self.spline.derivative(2)(np.asarray(t, dtype=float))

    def _dense(self) -> tuple[Array, Array]:
        t = np.linspace(self.t0, self.t1, max(2000, int(200 * self.revolutions) + 1))
        return t, self.angle(t)

    @property
    def revolutions(self) -> float:
        return float(abs(self.spline(self.t1) - self.spline(self.t0)) / TWO_PI)

    def time_at(self, theta) -> Array:
        """Times at which the crank reaches ``theta`` (from TDC, unwrapped) [s]."""
        t, th = self._dense()
        tt = np.interp(theta, th, t)
        for _ in range(3):  # Newton polish on the spline itself
            tt = tt - (self.angle(tt) - theta) / self.speed(tt)
        return np.clip(tt, self.t0, self.t1)

    @property
    def cycles(self) -> Array:
        """Indices ``k`` of the complete cycles, TDC ``2 pi k`` to TDC ``2 pi (k + 1)``."""
        a0, a1 = sorted((float(self.spline(self.t0)), float(self.spline(self.t1))))
        return np.arange(math.ceil(a0 / TWO_PI - 1e-9), math.floor(a1 / TWO_PI + 1e-9))

    @property
    def tdc_times(self) -> Array:
        ks = self.cycles
        return self.time_at(TWO_PI * np.r_[ks, ks[-1] + 1]) if len(ks) else np.empty(0)

    @property
    def mean_speed(self) -> float:
        return float((self.spline(self.t1) - self.spline(self.t0)) / (self.t1 - self.t0))

    def speed_fluctuation(self, n: int = 720) -> Array:
        """Coefficient ``(w_max - w_min) / w_mean`` of each complete cycle [1]."""
        out = []
        for k in self.cycles:
            w = self.speed(self.time_at(TWO_PI * (k + np.arange(n) / n)))
            out.append((w.max() - w.min()) / w.mean())
        return np.array(out)


def _knots(t0: float, t1: float, period: float, per_rev: int) -> Array:
    n = max(1, math.ceil((t1 - t0) / period * per_rev))
    inner = np.linspace(t0, t1, n + 1)
    return np.r_[[t0] * 3, inner, [t1] * 3]


def _lsq(t: Array, y: Array, knots: Array, w: Array | None = None) -> scipy.interpolate.BSpline:
    return scipy.interpolate.make_lsq_spline(t, y, knots, k=3, w=w)


def _period(t: Array, x: Array) -> float:
    """The dominant period of ``x`` (zero-padded FFT peak, refined by a parabola) [s]."""
    x = x - x.mean()
    n = 1 << (int(np.ceil(np.log2(len(x)))) + 3)
    X = np.abs(np.fft.rfft(x * np.hanning(len(x)), n))
    X[0] = 0.0
    k = int(np.argmax(X[1:-1])) + 1
    a, b, c = X[k - 1], X[k], X[k + 1]
    k = k + 0.5 * (a - c) / (a - 2 * b + c)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    return n * dt / k


def _model_s(geom, theta, order=1):
    _, ds, _, _ = geom.geometry(theta, order=order)
    return [np.reshape(d, np.shape(theta)) for d in ds]


KNOTS_PER_REV = (4, 6, 8, 12, 16)  # the candidates of knots_per_rev="auto"
#: samples per spline knot interval at least: the least-squares spline of the crank motion
#: stays well overdetermined (one new coefficient per interval)
MIN_SAMPLES_PER_KNOT = 4


def _samples_per_rev(rec: Recording, press) -> float:
    """Samples per crank revolution: from the angle channel's span where there is one,
    else from the model's speed (before the motion is known)."""
    t = rec.t
    if len(t) < 2 or t[-1] <= t[0]:
        return float(len(t))
    if rec.encoder is not None and rec.counts_per_rev:
        revs = abs(float(np.ptp(np.unwrap(rec.encoder, period=float(rec.counts_per_rev)))))
        revs /= float(rec.counts_per_rev)
    elif rec.angle is not None:
        revs = abs(float(np.ptp(np.unwrap(rec.angle)))) / TWO_PI
    else:
        revs = (t[-1] - t[0]) * float(np.real(press.omega)) / TWO_PI
    return len(t) / revs if revs > 0 else float(len(t))


def _bic(n: int, k: int, rms: float) -> float:
    """Bayesian information criterion of a least-squares fit (Schwarz 1978)."""
    return n * math.log(max(rms, 1e-300) ** 2) + k * math.log(n)


def crank_motion(
    rec: Recording,
    press,
    knots_per_rev: int | str = "auto",
    offset: float | None = None,
    fit_offset: bool = True,
) -> CrankMotion:
    """Crank angle from TDC and crank speed over the recording.

    With an encoder (or crank-angle) channel the recorded angle is smoothed by a cubic
    least-squares spline (``knots_per_rev`` knots a revolution), its zero placed at TDC by
    ``offset`` or, with ``fit_offset`` and a displacement channel, by fitting the model's
    ``s(theta_recorded - offset)`` to the displacement. Without one, the dead centres of the
    displacement give a first angle (TDC at ``2 pi k``, BDC at ``2 pi k + theta_BDC``), then
    the spline ``theta(t)`` and the sensor's gain and zero are fitted to the displacement by
    nonlinear least squares, ``d(t) = gain * s(theta(t)) + zero``: the smooth phase follows
    a speed that fluctuates within the cycle.

    Parameters
    ----------
    rec : Recording
    press : Press
        The model of the drive (station 0's geometry is used).
    knots_per_rev : int or "auto"
        Spline knots per revolution: the finest speed variation followed. ``"auto"`` picks
        the one of ``KNOTS_PER_REV`` with the smallest Bayesian information criterion, so a
        noisy sensor gets a stiffer spline and a fast fluctuation a finer one.
    """
    per_rev = _samples_per_rev(rec, press)
    if knots_per_rev == "auto":
        fits = [k for k in KNOTS_PER_REV if per_rev >= MIN_SAMPLES_PER_KNOT * k]
        if not fits:
            raise RecordingError(
                f"{rec.path}: {per_rev:.1f} samples a revolution are too few to follow the "
                f"crank motion (at least {MIN_SAMPLES_PER_KNOT * KNOTS_PER_REV[0]} needed: "
                f"{MIN_SAMPLES_PER_KNOT} per spline knot, {KNOTS_PER_REV[0]} knots a "
                "revolution); record at a higher sampling rate"
            )
        best = None
        for kpr in fits:
            m = crank_motion(rec, press, kpr, offset, fit_offset)
            bic = _bic(len(rec.t), len(m.spline.c), m.fit_rms)
            if best is None or bic < best[0]:
                best = (bic, m)
        return best[1]
    knots_per_rev = int(knots_per_rev)
    if per_rev < MIN_SAMPLES_PER_KNOT * knots_per_rev:
        most = int(per_rev // MIN_SAMPLES_PER_KNOT)
        raise RecordingError(
            f"{rec.path}: {per_rev:.1f} samples a revolution are too few for {knots_per_rev} "
            f"spline knots a revolution (at least {MIN_SAMPLES_PER_KNOT} samples a knot); "
            + (
                f"use knots_per_rev <= {most} or record at a higher sampling rate"
                if most
                else "record at a higher sampling rate"
            )
        )
    geom = press.geometry
    t = rec.t
    if rec.encoder is not None or rec.angle is not None:
        if rec.encoder is not None:
            cpr = float(rec.counts_per_rev)
            raw = (np.unwrap(rec.encoder, period=cpr) + 0.5) * TWO_PI / cpr  # count centres
            source = "encoder"
        else:
            raw, source = rec.angle, "angle"
        if raw[-1] < raw[0]:
            raw = -raw
        period = TWO_PI * (t[-1] - t[0]) / (raw[-1] - raw[0])
        spl = _lsq(t, raw, _knots(t[0], t[-1], period, knots_per_rev))
        angle_rms = float(np.sqrt(np.mean((spl(t) - raw) ** 2)))
        off = 0.0 if offset is None else float(offset)
        gain = zero = res = None
        if offset is None and fit_offset and rec.displacement is not None:
            th = spl(t)
            off, gain, zero, res = _fit_offset(geom, th, rec.displacement)
        c = spl.c.copy()
        c -= off  # a B-spline's coefficients sum to the function: shifting them shifts theta
        return CrankMotion(
            scipy.interpolate.BSpline(spl.t, c, 3),
            t[0],
            t[-1],
            source,
            off,
            gain,
            zero,
            res,
            angle_rms,
            knots_per_rev,
        )
    if rec.displacement is None:
        raise RecordingError(
            f"{rec.path}: the crank motion needs an encoder, a crank-angle or a "
            f"displacement channel"
        )
    return _motion_from_displacement(rec, geom, knots_per_rev)


def _fit_offset(geom, th, d):
    """Phase ``off`` and sensor gain/zero so that ``d ~ gain s(th - off) + zero``."""
    grid = np.linspace(0.0, TWO_PI, 73)[:-1]
    best = None
    for g0 in grid:
        s = _model_s(geom, th - g0, 0)[0]
        A = np.column_stack([s, np.ones_like(s)])
        coef, *_ = np.linalg.lstsq(A, d, rcond=None)
        r = float(np.sum((A @ coef - d) ** 2))
        if best is None or r < best[0]:
            best = (r, g0, coef)

    def fun(x):
        return x[1] * _model_s(geom, th - x[0], 0)[0] + x[2] - d

    def jac(x):
        s, s1 = _model_s(geom, th - x[0], 1)
        return np.column_stack([-x[1] * s1, s, np.ones_like(s)])

    sol = scipy.optimize.least_squares(fun, [best[1], *best[2]], jac=jac, method="lm")
    off = float(np.mod(sol.x[0] + np.pi, TWO_PI) - np.pi)
    return off, float(sol.x[1]), float(sol.x[2]), float(np.sqrt(np.mean(sol.fun**2)))


def _motion_from_displacement(rec: Recording, geom, knots_per_rev: int) -> CrankMotion:
    t, d = rec.t, rec.displacement
    period = _period(t, d)
    n_per = period / rec.dt
    if (t[-1] - t[0]) < 1.5 * period:
        raise RecordingError(
            f"{rec.path}: {(t[-1] - t[0]) / period:.2f} revolutions recorded; "
            f"recovering the crank motion from the displacement needs at least "
            f"1.5"
        )
    starts = []
    for sign in (1.0, -1.0):  # a sensor may read the height (up) instead of s (down)
        try:
            starts.append(
                _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign, refine=False)
            )
        except RecordingError:
            if sign > 0:
                raise
    # refine the orientation whose dead centres explain the signal better
    sign = min(starts, key=lambda f: f[0])[1]
    return _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign)


def _fit_displacement(rec, geom, knots_per_rev, period, n_per, sign, refine=True):
    t, d = rec.t, rec.displacement
    win = max(5, int(n_per / 25) | 1)
    ds = sign * (scipy.signal.savgol_filter(d, win, 2) if win < len(d) else d)
    span = float(ds.max() - ds.min())
    kw = dict(distance=max(1, int(0.6 * n_per)), prominence=0.5 * span)
    tdc, _ = scipy.signal.find_peaks(-ds, **kw)
    bdc, _ = scipy.signal.find_peaks(ds, **kw)
    if len(tdc) + len(bdc) < 2:
        raise RecordingError(f"{rec.path}: no dead centres found in the displacement")
    theta_bdc = float(geom.theta_bdc)
    events = sorted([(t[i], 0) for i in tdc] + [(t[i], 1) for i in bdc])
    # number the events: each TDC -> BDC or BDC -> TDC step is one half-cycle
    ang = []
    if events[0][1] == 0:
        a = 0.0
    else:
        a = theta_bdc
    ang.append(a)
    for (tp, kp), (tn, kn) in zip(events[:-1], events[1:], strict=True):
        gapcyc = (tn - tp) / period
        if kp == 0 and kn == 1:
            a += theta_bdc + TWO_PI * round(gapcyc - theta_bdc / TWO_PI)
        elif kp == 1 and kn == 0:
            a += (TWO_PI - theta_bdc) + TWO_PI * round(gapcyc - (1 - theta_bdc / TWO_PI))
        else:
            a += TWO_PI * max(1, round(gapcyc))
        ang.append(a)
    te = np.array([e[0] for e in events])
    ang = np.array(ang)
    w0 = TWO_PI / period
    te = np.r_[t[0], te, t[-1]]
    ang = np.r_[ang[0] - w0 * (te[1] - t[0]), ang, ang[-1] + w0 * (t[-1] - te[-2])]
    if te[1] == te[0]:
        te, ang = te[1:], ang[1:]
    if te[-1] == te[-2]:
        te, ang = te[:-1], ang[:-1]
    th0 = scipy.interpolate.PchipInterpolator(te, ang)(t)
    knots = _knots(t[0], t[-1], period, knots_per_rev)
    spl = _lsq(t, th0, knots)
    B = scipy.interpolate.BSpline.design_matrix(t, knots, 3).toarray()
    s_ = _model_s(geom, th0, 0)[0]
    (g0, z0), *_ = np.linalg.lstsq(np.column_stack([s_, np.ones_like(s_)]), d, rcond=None)
    m = B.shape[1]

    def fun(x):
        return x[m] * _model_s(geom, B @ x[:m], 0)[0] + x[m + 1] - d

    def jac(x):
        s, s1 = _model_s(geom, B @ x[:m], 1)
        return np.column_stack([(x[m] * s1)[:, None] * B, s, np.ones_like(s)])

    if not refine:  # the cost of the start, for choosing the orientation
        return float(np.sum(fun(np.r_[spl.c, g0, z0]) ** 2)), sign
    x, r = _gauss_newton(fun, jac, np.r_[spl.c, g0, z0])
    # number the cycles from the first TDC in the recording
    shift = TWO_PI * math.floor(float(scipy.interpolate.BSpline(knots, x[:m], 3)(t[0])) / TWO_PI)
    spl = scipy.interpolate.BSpline(knots, x[:m] - shift, 3)
    rms = float(np.sqrt(np.mean(r**2)))
    return CrankMotion(
        spl,
        t[0],
        t[-1],
        "displacement",
        float(spl(t[0])),
        float(x[m]),
        float(x[m + 1]),
        rms,
        None,
        knots_per_rev,
    )


def _gauss_newton(fun, jac, x, max_iter: int = 50, tol: float = 1e-10):
    """Levenberg-Marquardt on the normal equations (few parameters, many samples)."""
    r = fun(x)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(max_iter):
        J = jac(x)
        A = J.T @ J
        g = J.T @ r
        D = np.diag(np.diag(A)) + 1e-300
        while True:
            step = np.linalg.solve(A + mu * D, -g)
            xn = x + step
            rn = fun(xn)
            cn = float(rn @ rn)
            if cn <= cost:
                mu = max(mu / 10, 1e-12)
                break
            mu *= 10
            if mu > 1e8:
                return x, r
        done = cost - cn <= tol * cost
        x, r, cost = xn, rn, cn
        if done:
            break
    return x, r


# ----- model at the measured motion -------------------------------------------------------------
def model_signals(press, motion: CrankMotion, t, torque: bool = False) -> dict[str, Array]:
    """Slide displacement, velocity and acceleration of the model at the measured motion.

    ``v = s' theta_dot``, ``a = s'' theta_dot^2 + s' theta_ddot`` with the geometric
    derivatives of station 0 (MODEL.md), so a speed that varies is handled. With
    ``torque``, also the crank torque of the inverse dynamics at the measured
    ``theta``, ``theta_dot`` and ``theta_ddot`` (:meth:`Press.response`, flywheel included).
    """
    t = np.asarray(t, dtype=float)
    th, w, wd = motion.angle(t), motion.speed(t), motion.acceleration(t)
    s, s1, s2 = _model_s(press.geometry, th, 2)
    out = {"theta": th, "displacement": s, "velocity": s1 * w, "acceleration": s2 * w**2 + s1 * wd}
    if torque:
        flat = press.response(th.ravel(), psi_dot=w.ravel(), psi_ddot=wd.ravel()).torque
        out["torque"] = np.reshape(flat, th.shape)
    return out


def _slide_load_at(press, theta, omega, theta_ddot) -> Array:
    th = np.asarray(theta, dtype=float)
    st = press.response(th.ravel(), psi_dot=np.ravel(omega), psi_ddot=np.ravel(theta_ddot))
    return np.reshape(-np.asarray(st.stations[0].wrist_pin_force)[1], th.shape)


def slide_load(press, motion: CrankMotion, t) -> Array:
    """The drive's pull ``P`` on station 0's slide along its line at the measured motion [N].

    ``P = -R_B,y``, the vertical component of the rod's force at the wrist pin, positive when
    the rod pulls the slide toward the crank: against the process force near BDC (it then
    carries the die load, the slide's inertia and weight and the guide friction). Under
    ``P`` the frame, the rod, the pins and the crankshaft stretch, lumped into one spring
    of stiffness ``k``: the slide stops higher by ``P / k`` (:func:`calibrate`'s
    ``compliance = 1 / k``).
    """
    t = np.asarray(t, dtype=float)
    return _slide_load_at(press, motion.angle(t), motion.speed(t), motion.acceleration(t))


_SIGNAL_UNITS = {
    "displacement": "m",
    "acceleration": "m/s^2",
    "velocity": "m/s",
    "torque": "N*m",
    "current": "A",
}


@dataclass
class SignalComparison:
    """One signal, measured against the model, cycle by cycle on a crank-angle grid.

    ``measured`` and ``model`` have shape ``(n_cycles, n_angles)`` at angles ``theta`` from
    TDC; deviations are in % of the model's peak ``|x|`` (``peak``). ``zero`` is the sensor
    zero removed from the measurement before comparing (the mean deviation, when
    ``zero_offset``), in SI.
    """

    name: str
    unit: str
    theta: Array
    cycles: Array
    measured: Array
    model: Array
    peak: float
    zero: float

    @property
    def deviation(self) -> Array:
        return self.measured - self.model

    @property
    def rms_pct(self) -> Array:
        """RMS deviation of each cycle [% of the model's peak]."""
        return 100.0 * np.sqrt(np.mean(self.deviation**2, axis=1)) / self.peak

    @property
    def peak_pct(self) -> Array:
        """Largest deviation of each cycle [% of the model's peak]."""
        return 100.0 * np.max(np.abs(self.deviation), axis=1) / self.peak

    @property
    def worst_angle(self) -> Array:
        """Crank angle from TDC of each cycle's largest deviation [rad]."""
        return self.theta[np.argmax(np.abs(self.deviation), axis=1)]

    @property
    def mean_deviation(self) -> Array:
        """Deviation of the cycle-averaged measurement from the cycle-averaged model."""
        return self.measured.mean(axis=0) - self.model.mean(axis=0)

    @property
    def mean_rms_pct(self) -> float:
        """RMS deviation of the mean cycle [%]: noise and vibration not locked to the crank
        average out."""
        return float(100.0 * np.sqrt(np.mean(self.mean_deviation**2)) / self.peak)

    @property
    def mean_peak_pct(self) -> float:
        return float(100.0 * np.max(np.abs(self.mean_deviation)) / self.peak)

    @property
    def mean_worst_angle(self) -> float:
        """Where the mean cycle departs most from the model [rad from TDC]."""
        return float(self.theta[np.argmax(np.abs(self.mean_deviation))])

    @property
    def scatter_pct(self) -> float:
        """Cycle-to-cycle scatter: RMS over the cycle of the standard deviation across cycles
        [% of the model's peak]."""
        if len(self.cycles) < 2:
            return float("nan")
        return float(100.0 * np.sqrt(np.mean(np.var(self.measured, axis=0, ddof=1))) / self.peak)

    def summary(self) -> dict[str, float]:
        return {
            "cycles": len(self.cycles),
            "rms_pct": float(self.rms_pct.mean()),
            "peak_pct": float(self.peak_pct.mean()),
            "mean_rms_pct": self.mean_rms_pct,
            "mean_peak_pct": self.mean_peak_pct,
            "scatter_pct": self.scatter_pct,
            "worst_angle_deg": math.degrees(self.mean_worst_angle),
        }


def _on_angle(rec_t: Array, x: Array, motion: CrankMotion, ks: Array, n: int):
    grid = np.arange(n) / n * TWO_PI
    theta = TWO_PI * ks[:, None] + grid[None, :]
    tt = motion.time_at(theta.ravel()).reshape(theta.shape)
    return grid, tt, np.interp(tt, rec_t, x)


def compare(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    n_angles: int = 360,
    signals: tuple[str, ...] = ("displacement", "acceleration", "torque"),
    zero_offset: bool = True,
) -> dict[str, SignalComparison]:
    """Measured signals against the model of the same drive at the measured speed.

    Each complete cycle (TDC to TDC of the recovered motion) is resampled to ``n_angles``
    crank angles; the model is evaluated at the same instants with the measured
    ``theta``, ``theta_dot`` and ``theta_ddot``. With ``zero_offset`` the mean
    deviation of a signal (a sensor zero: a potentiometer mounted anywhere, an
    accelerometer's bias) is removed first. When the motion was recovered from the
    displacement itself, the displacement comparison is not independent of the fit:
    use an encoder to judge the displacement model.
    """
    motion = motion or crank_motion(rec, press)
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    out = {}
    for name in signals:
        x = getattr(rec, name, None)
        if x is None:
            continue
        if name == "displacement" and motion.gain is not None and motion.gain < 0:
            x = -x  # a sensor reading the height: turned to the model's s (down)
        grid, tt, meas = _on_angle(rec.t, x, motion, ks, n_angles)
        mod = model_signals(press, motion, tt.ravel(), torque=name == "torque")[name]
        mod = mod.reshape(tt.shape)
        zero = float(np.mean(meas - mod)) if zero_offset else 0.0
        out[name] = SignalComparison(
            name, _SIGNAL_UNITS[name], grid, ks, meas - zero, mod, float(np.max(np.abs(mod))), zero
        )
    return out


CURRENT_PARAMETERS = ("motor_constant", "current_zero")


def compare_current(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    motor_constant: float | None = None,
    n_angles: int = 360,
) -> tuple[SignalComparison, Calibration]:
    """The motor current against the model's crank torque through a motor constant.

    Model: ``i(t) = T(t) / K + i_0``, ``T`` the crank torque of the inverse dynamics at the
    measured motion (:meth:`Press.response`: loads, friction, flywheel), ``K`` [N m/A] the
    crank torque per ampere (the motor's torque constant times the transmission ratio and
    efficiency; the rotor's inertia belongs to the flywheel) and ``i_0`` [A] the no-load
    current and the sensor's zero. With ``motor_constant`` given only ``i_0`` is fitted;
    else both, by linear least squares on all samples (``1 / K`` is linear; ``K``'s
    standard error by the delta method, ``se(1/K) K^2``). Returns the cycle-by-cycle
    comparison of the current (``zero`` = ``i_0``) and the fit.
    """
    if rec.current is None:
        raise RecordingError(f"{rec.path}: no motor current channel")
    motion = motion or crank_motion(rec, press)
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    torque = model_signals(press, motion, rec.t, torque=True)["torque"]
    i = rec.current
    n = len(i)
    if motor_constant is None:
        A = np.column_stack([torque, np.ones(n)])
        coef, *_ = np.linalg.lstsq(A, i, rcond=None)
        res = i - A @ coef
        sigma2 = float(res @ res / (n - 2))
        cov_c = np.linalg.inv(A.T @ A) * sigma2
        if not coef[0] > 0:
            raise RecordingError(
                f"{rec.path}: the motor current does not rise with the model's "
                f"crank torque (slope {coef[0]:.3g} A/(N m)): no motor constant "
                f"can be fitted; give one ([validation] motor_constant)"
            )
        K = 1.0 / coef[0]
        # (K, i0) = (1 / c0, c1): Jacobian diag(-K^2, 1)
        Jd = np.array([[-K * K, 0.0], [0.0, 1.0]])
        cov = Jd @ cov_c @ Jd.T
        names, x = CURRENT_PARAMETERS, {"motor_constant": K, "current_zero": float(coef[1])}
        fixed: dict[str, float] = {}
    else:
        K = float(motor_constant)
        i0 = float(np.mean(i - torque / K))
        res = i - torque / K - i0
        sigma2 = float(res @ res / (n - 1))
        cov = np.array([[sigma2 / n]])
        names, x = ("current_zero",), {"current_zero": i0}
        fixed = {"motor_constant": K}
    se = dict(zip(names, map(float, np.sqrt(np.diag(cov))), strict=True))
    cal = Calibration(
        names,
        x,
        se,
        cov,
        math.sqrt(sigma2),
        n,
        True,
        "linear least squares",
        res,
        i - torque / K,
        fixed,
    )
    i0 = x["current_zero"]
    grid, tt, meas = _on_angle(rec.t, i, motion, ks, n_angles)
    # the model at the samples, resampled as the measurement is: a torque peak narrower than
    # a few samples (blanking) is cut the same way in both
    mod = np.interp(tt, rec.t, torque / K)
    comp = SignalComparison(
        "current", "A", grid, ks, meas - i0, mod, float(np.max(np.abs(mod))), i0
    )
    return comp, cal


# ----- spectrum ---------------------------------------------------------------------------------
def model_harmonics(
    press,
    omega: float | None = None,
    orders: int = 20,
    n: int = 4096,
    quantity: str = "acceleration",
) -> Array:
    """Amplitudes of the crank orders 1..``orders`` of the model at constant speed.

    One revolution of the closed form ``a = s''(theta) omega^2`` (or ``s``) on ``n`` angles,
    FFT: exact to rounding for ``n`` above twice the highest order that matters.
    """
    w = float(press.omega if omega is None else omega)
    theta = np.arange(n) / n * TWO_PI
    s, s1, s2 = _model_s(press.geometry, theta, 2)
    x = s2 * w**2 if quantity == "acceleration" else s
    X = np.fft.rfft(x) / n
    return 2.0 * np.abs(X[1 : orders + 1])


@dataclass
class Spectrum:
    """Order and frequency content of a measured signal against the rigid model.

    ``orders`` 1..n with ``measured`` and ``model`` harmonic amplitudes (order analysis: the
    signal resampled to crank angle over whole cycles, so a fluctuating speed does not smear
    the harmonics), ``model_constant`` the closed-form amplitudes at the mean speed.
    ``f``, ``psd`` and ``residual_psd`` are Welch spectra of the signal and of its
    deviation from the model at the measured motion ([unit^2/Hz]); ``dominant`` the largest
    peaks of the measured spectrum [Hz]. ``f_min`` is where the model's harmonics end (half
    an order above the last one larger than 0.1 % of the largest): ``residual_peak`` and
    ``beyond_peak`` are the largest peaks of the residual and of the measured spectrum above
    it [Hz], the vibration the rigid model does not contain.
    """

    name: str
    crank_frequency: float
    orders: Array
    measured: Array
    model: Array
    model_constant: Array
    f: Array
    psd: Array
    residual_psd: Array
    dominant: Array
    f_min: float  # the model's harmonics end here [Hz]
    residual_peak: float
    beyond_peak: float
    beyond_rms: float  # RMS of the measured signal above f_min [unit]
    residual_rms: float  # RMS of the residual measured - model [unit]

    @property
    def harmonic_error_pct(self) -> Array:
        """(measured - model) / model amplitude per order [%]."""
        return 100.0 * (self.measured - self.model) / self.model


def _order_amplitudes(x_theta: Array, n_cycles: int, orders: int) -> Array:
    X = np.fft.rfft(x_theta) / x_theta.size
    idx = n_cycles * np.arange(1, orders + 1)
    return 2.0 * np.abs(X[idx])


def spectrum(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    name: str = "acceleration",
    orders: int = 20,
    nperseg: int | None = None,
    f_min: float | None = None,
    n_dominant: int = 5,
) -> Spectrum:
    """Harmonics of the crank frequency, measured and model, and what lies between them.

    Order analysis: the signal over the complete cycles is resampled to a uniform
    crank-angle grid (at least as many points a revolution as samples) and Fourier
    transformed; order ``k`` is bin ``k n_cycles``. Welch (``scipy.signal.welch``, Hann
    window, ``nperseg`` default about 8 revolutions) gives the frequency content of the
    signal and of its residual ``measured - model``; the residual's peak is what the rigid
    model does not contain (a structural resonance, the belt, the motor). ``name`` is
    ``"acceleration"`` or ``"displacement"`` (a potentiometer carries the same vibration,
    smaller by ``(2 pi f)^2``; a sensor reading the height is turned to ``s`` as in
    :func:`compare`).
    """
    motion = motion or crank_motion(rec, press)
    x = getattr(rec, name, None)
    if x is None:
        raise RecordingError(f"{rec.path}: no {name} channel")
    if name == "displacement" and motion.gain is not None and motion.gain < 0:
        x = -x
    ks = motion.cycles
    if len(ks) == 0:
        raise RecordingError(f"{rec.path}: no complete crank cycle (TDC to TDC) recorded")
    f_crank = motion.mean_speed / TWO_PI
    n_rev = 1 << int(np.ceil(np.log2(max(4 * orders, rec.fs / f_crank))))
    _, tt, meas = _on_angle(rec.t, x, motion, ks, n_rev)
    mod = model_signals(press, motion, tt.ravel())[name].reshape(tt.shape)
    nc = len(ks)
    h_meas = _order_amplitudes(meas.ravel(), nc, orders)
    h_mod = _order_amplitudes(mod.ravel(), nc, orders)
    h_const = model_harmonics(
        press, motion.mean_speed, orders, quantity="acceleration" if name == "acceleration" else "s"
    )
    # Welch over the span of the complete cycles
    t0, t1 = motion.tdc_times[0], motion.tdc_times[-1]
    sel = (rec.t >= t0) & (rec.t <= t1)
    ts, xs = rec.t[sel], x[sel]
    res = xs - model_signals(press, motion, ts)[name]
    res = res - res.mean()
    fs = rec.fs
    if nperseg is None:
        nperseg = min(len(xs), 1 << int(np.round(np.log2(8 * fs / f_crank))))
    f, P = scipy.signal.welch(xs - xs.mean(), fs=fs, window="hann", nperseg=nperseg)
    _, R = scipy.signal.welch(res, fs=fs, window="hann", nperseg=nperseg)
    df = f[1] - f[0]
    if f_min is None:  # above the model's last harmonic of note (0.1 % of the largest)
        k_last = int(np.nonzero(h_mod >= 1e-3 * h_mod.max())[0][-1]) + 1
        f_min = (k_last + 0.5) * f_crank
    pk, _ = scipy.signal.find_peaks(P)
    pk = pk[np.argsort(P[pk])[::-1]][:n_dominant]
    above = f >= f_min
    residual_peak = float(f[above][np.argmax(R[above])])
    beyond_peak = float(f[above][np.argmax(P[above])])
    return Spectrum(
        name,
        f_crank,
        np.arange(1, orders + 1),
        h_meas,
        h_mod,
        h_const,
        f,
        P,
        R,
        np.sort(f[pk]),
        float(f_min),
        residual_peak,
        beyond_peak,
        float(np.sqrt(np.sum(P[above]) * df)),
        float(np.sqrt(np.mean(res**2))),
    )


# ----- calibration ------------------------------------------------------------------------------
CALIBRATION_PARAMETERS = ("e", "l", "r", "gain", "zero", "phase", "compliance")


@dataclass
class Calibration:
    """Least-squares estimates with standard errors and confidence intervals.

    ``x`` maps a parameter to its estimate [SI], ``stderr`` to its standard error from
    ``cov = (J^T J)^-1 sigma^2`` with ``sigma^2 = SSR / (n - p)``; ``interval(level)`` gives
    the normal-approximation confidence interval.
    """

    names: tuple[str, ...]
    x: dict[str, float]
    stderr: dict[str, float]
    cov: Array
    sigma: float
    n: int
    success: bool
    message: str
    residual: Array | None = None  # measured - calibrated model at the samples [SI]
    start_residual: Array | None = None  # measured - model with the starting values [SI]
    fixed: dict[str, float] = field(default_factory=dict)  # given, not fitted [SI]

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + level / 2))
        return self.x[name] - z * self.stderr[name], self.x[name] + z * self.stderr[name]

    @property
    def correlation(self) -> Array:
        d = np.sqrt(np.diag(self.cov))
        return self.cov / np.outer(d, d)


def calibrate(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    params: tuple[str, ...] = ("e", "l", "gain", "zero", "phase"),
) -> Calibration:
    """Fit drive and sensor parameters to the displacement by least squares.

    Model: ``d(t) = gain * (s(theta_enc(t) - phase; r, l, e) - compliance * P(t)) + zero``
    with ``theta_enc`` the recorded crank angle (encoder or angle channel, smoothed), so the
    angle is independent of the displacement it is fitted to, and ``P`` the drive's pull on
    the slide (:func:`slide_load`, the inverse dynamics at the measured motion, the process
    loads included): ``compliance`` [m/N] is the inverse of the stiffness of the frame and
    drive under load, seen as the slide stopping short near BDC. Parameters not fitted keep
    the press's values (``gain = 1``, ``zero = 0``, ``phase`` = the motion's offset,
    ``compliance = 0``, rigid). ``scipy.optimize.least_squares``; confidence intervals from
    the Jacobian at the solution, ``(J^T J)^-1 sigma^2``.
    """
    from .model.mechanism.crank_slider import CrankSlider

    bad = [p for p in params if p not in CALIBRATION_PARAMETERS]
    if bad:
        raise StudyError(f"unknown calibration parameters {bad}; known: {CALIBRATION_PARAMETERS}")
    if rec.displacement is None:
        raise RecordingError(f"{rec.path}: calibration needs a displacement channel")
    if rec.encoder is None and rec.angle is None:
        raise RecordingError(
            f"{rec.path}: calibration needs an encoder or crank-angle channel "
            f"(an angle independent of the displacement)"
        )
    motion = motion or crank_motion(rec, press)
    th_rec = motion.angle(rec.t) + motion.offset  # the recorded angle, smoothed
    base = {
        "r": float(press.r),
        "l": float(press.l),
        "e": float(press.e),
        "gain": motion.gain if motion.gain is not None else 1.0,
        "zero": motion.zero if motion.zero is not None else 0.0,
        "phase": motion.offset,
        "compliance": 0.0,
    }
    d = rec.displacement
    load = slide_load(press, motion, rec.t) if "compliance" in params else 0.0
    if "compliance" in params and np.ptp(load) <= 0:
        raise StudyError(
            "compliance calibration needs a load on the slide that varies over "
            "the cycle (a process load or the slide's mass); the press has none"
        )

    def values(x):
        v = dict(base)
        v.update(zip(params, x, strict=True))
        return v

    # the compliance is solved for in um/kN (1e-9 m/N), so that finite differences see it
    unit = np.array([1e-9 if p == "compliance" else 1.0 for p in params])

    def fun(xu):
        v = values(xu * unit)
        geom = CrankSlider(v["r"], v["l"], v["e"])
        s_ = _model_s(geom, th_rec - v["phase"], 0)[0] - v["compliance"] * load
        return v["gain"] * s_ + v["zero"] - d

    x0 = np.array([base[p] for p in params]) / unit
    scale = np.array(
        [
            {
                "r": 1e-3,
                "l": 1e-3,
                "e": 1e-3,
                "gain": 1e-2,
                "zero": 1e-4,
                "phase": 1e-2,
                "compliance": 1.0,
            }[p]
            for p in params
        ]
    )
    sol = scipy.optimize.least_squares(fun, x0, x_scale=scale, method="trf", diff_step=1e-7)
    n, p = len(d), len(params)
    J = sol.jac / unit[None, :]
    sigma2 = float(np.sum(sol.fun**2) / (n - p))
    cov = np.linalg.pinv(J.T @ J) * sigma2
    se = np.sqrt(np.diag(cov))
    sol.x = sol.x * unit
    return Calibration(
        tuple(params),
        dict(zip(params, map(float, sol.x), strict=True)),
        dict(zip(params, map(float, se), strict=True)),
        cov,
        math.sqrt(sigma2),
        n,
        bool(sol.success),
        str(sol.message),
        sol.fun.copy(),
        fun(x0),
    )


def stiffness_interval(cal: Calibration, level: float = 0.95) -> tuple[float, float, float]:
    """Stiffness ``k = 1 / compliance`` [N/m] and its interval from the compliance's.

    The interval of ``k`` is the image of the compliance's, ``(1/hi, 1/lo)``: ``inf`` as
    the upper end when the compliance's interval reaches 0 (a drive as stiff as the
    measurement can tell), and ``k`` itself ``inf`` for a compliance <= 0.
    """
    c = cal.x["compliance"]
    lo, hi = cal.interval("compliance", level)
    k = 1.0 / c if c > 0 else math.inf
    return k, (1.0 / hi if hi > 0 else math.inf), (1.0 / lo if lo > 0 else math.inf)


TORQUE_PARAMETERS = ("friction", "flywheel", "torque_zero")


def calibrate_torque(
    rec: Recording,
    press,
    motion: CrankMotion | None = None,
    params: tuple[str, ...] = TORQUE_PARAMETERS,
) -> Calibration:
    """Fit friction, flywheel inertia and the torque sensor's zero to a crank torque channel.

    Model: ``T(t) = T_model(theta, theta_dot, theta_ddot; k_f friction, J_f) + zero`` with
    the inverse dynamics of :meth:`Press.response` at the measured motion. ``friction`` is
    ``k_f``, one factor on all the friction coefficients of the press (1 = as in the study),
    ``flywheel`` the flywheel inertia [kg m^2] (it shows only where the speed fluctuates),
    ``torque_zero`` [N m]. Confidence intervals as :func:`calibrate`.
    """
    from dataclasses import fields, replace

    bad = [p for p in params if p not in TORQUE_PARAMETERS]
    if bad:
        raise StudyError(f"unknown torque calibration parameters {bad}; known: {TORQUE_PARAMETERS}")
    if rec.torque is None:
        raise RecordingError(f"{rec.path}: torque calibration needs a crank torque channel")
    motion = motion or crank_motion(rec, press)
    th, w, wd = motion.angle(rec.t), motion.speed(rec.t), motion.acceleration(rec.t)
    fr = press.friction
    coef = ("main_bearing", "crank_pin", "wrist_pin", "guide")
    top = max(float(getattr(fr, c)) for c in coef)
    base = {"friction": 1.0, "flywheel": float(press.masses.flywheel), "torque_zero": 0.0}
    assert {f.name for f in fields(fr)} >= set(coef)

    def model(x):
        v = dict(base)
        v.update(zip(params, x, strict=True))
        f = replace(fr, **{c: v["friction"] * float(getattr(fr, c)) for c in coef})
        p = press.with_(friction=f, masses=replace(press.masses, flywheel=v["flywheel"]))
        return (
            np.reshape(p.response(th, psi_dot=w, psi_ddot=wd).torque, th.shape) + v["torque_zero"]
        )

    def fun(x):
        return model(x) - rec.torque

    x0 = np.array([base[p] for p in params])
    hi = {"friction": 1.0 / top if top > 0 else np.inf, "flywheel": np.inf, "torque_zero": np.inf}
    lo = {"friction": 0.0, "flywheel": 0.0, "torque_zero": -np.inf}
    scale = np.array(
        [
            {"friction": 0.1, "flywheel": 0.01 + 0.1 * base["flywheel"], "torque_zero": 1.0}[p]
            for p in params
        ]
    )
    sol = scipy.optimize.least_squares(
        fun,
        x0,
        x_scale=scale,
        method="trf",
        diff_step=1e-6,
        bounds=([lo[p] for p in params], [hi[p] for p in params]),
    )
    n, k = len(rec.t), len(params)
    sigma2 = float(np.sum(sol.fun**2) / (n - k))
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * sigma2
    se = np.sqrt(np.diag(cov))
    return Calibration(
        tuple(params),
        dict(zip(params, map(float, sol.x), strict=True)),
        dict(zip(params, map(float, se), strict=True)),
        cov,
        math.sqrt(sigma2),
        n,
        bool(sol.success),
        str(sol.message),
    )


# ----- synthetic recordings ---------------------------------------------------------------------
@dataclass
class Truth:
    """What a synthetic recording was made from (SI)."""

    theta: Array  # crank angle from TDC at the samples [rad]
    omega: Array  # crank speed [rad/s]
    theta_ddot: Array
    displacement: Array  # the model's s, before the sensor
    acceleration: Array  # the model's a, before the sensor and the resonance
    resonance: Array  # the added structural vibration [m/s^2]
    theta0: float  # crank angle from TDC at t = 0 [rad]
    encoder_offset: float  # model angle = encoder angle - encoder_offset [rad]
    params: dict[str, float]
    deflection: Array | None = None  # the slide's deflection under load, P / k [m]


def synthetic_recording(
    press,
    duration: float = 2.0,
    fs: float = 2000.0,
    fluctuation: float = 0.04,
    fluctuation_phase: float = 0.3,
    theta0: float = 0.7,
    noise_s: float = 5e-5,
    noise_a: float = 0.2,
    gain_s: float = 1.0,
    zero_s: float = 0.0,
    gain_a: float = 1.0,
    zero_a: float = 0.0,
    resonance: tuple[float, float, float] | None = None,
    counts_per_rev: int | None = None,
    encoder_offset: float = 0.0,
    speed_harmonics: tuple[tuple[int, float, float], ...] = (),
    noise_torque: float | None = None,
    motor_constant: float | None = None,
    current_zero: float = 0.0,
    noise_current: float = 0.05,
    stiffness: float | None = None,
    seed: int = 0,
) -> tuple[Recording, Truth]:
    """A recording of the model ``press`` with a known motion, sensors and vibration.

    The crank turns as ``theta = theta0 + w t + (delta / 2) sin(w t + fluctuation_phase)``
    (``w = press.omega``), so its speed fluctuates once a revolution with coefficient
    ``delta = fluctuation``. The potentiometer reads ``gain_s s + zero_s`` plus white noise
    ``noise_s`` [m]; the accelerometer ``gain_a (a + resonance) + zero_a`` plus ``noise_a``
    [m/s^2], where ``resonance = (frequency [Hz], damping ratio, amplitude [m/s^2])`` is a
    damped mode struck at every BDC. An encoder (``counts_per_rev``) counts
    ``floor((theta + encoder_offset) cpr / 2 pi)``. ``speed_harmonics`` adds terms
    ``(order k, relative amplitude A, phase)`` to the speed, ``w A cos(k w t + phase)`` (the
    load of several stations fluctuates the speed several times a revolution). With
    ``noise_torque`` [N m] a crankshaft torque sensor reads the model's crank torque
    (:meth:`Press.response` at the motion) plus that noise. With ``motor_constant`` ``K``
    [N m/A] a motor current channel reads ``T / K + current_zero`` plus ``noise_current``
    [A] (``T`` the crank torque). With ``stiffness`` ``k`` [N/m] the slide deflects by
    ``P / k`` (``P``: :func:`slide_load`, the drive's pull on the slide, evaluated at the
    rigid position), upward, and the potentiometer sees the deflected slide (the
    accelerometer the rigid motion: the quasi-static deflection's own acceleration, a shock
    at breakthrough, is left to the frame mode).
    """
    rng = np.random.default_rng(seed)
    w = float(press.omega)
    t = np.arange(int(round(duration * fs))) / fs
    amp = 0.5 * fluctuation
    ph = w * t + fluctuation_phase
    theta = theta0 + w * t + amp * np.sin(ph)
    omega = w * (1.0 + amp * np.cos(ph))
    tdd = -w * w * amp * np.sin(ph)
    for k, ak, phk in speed_harmonics:
        arg = k * w * t + phk
        theta = theta + ak / k * np.sin(arg)
        omega = omega + w * ak * np.cos(arg)
        tdd = tdd - k * w * w * ak * np.sin(arg)
    s, s1, s2 = _model_s(press.geometry, theta, 2)
    a = s2 * omega**2 + s1 * tdd
    rigid_s, rigid_a = s, a
    if stiffness is not None:
        s = s - _slide_load_at(press, theta, omega, tdd) / stiffness
    vib = np.zeros_like(t)
    if resonance is not None:
        fr, zeta, ampr = resonance
        wn = TWO_PI * fr
        wd = wn * math.sqrt(1 - zeta * zeta)
        tb = float(press.geometry.theta_bdc)
        ks = np.arange(
            math.floor((theta[0] - tb) / TWO_PI), math.ceil((theta[-1] - tb) / TWO_PI) + 1
        )
        for k in ks:
            tk = float(np.interp(tb + TWO_PI * k, theta, t, left=np.nan, right=np.nan))
            if not np.isfinite(tk):
                continue
            tau = t - tk
            on = tau >= 0
            vib[on] += ampr * np.exp(-zeta * wn * tau[on]) * np.sin(wd * tau[on])
    disp = gain_s * s + zero_s + rng.normal(0.0, noise_s, t.size)
    acc = gain_a * (a + vib) + zero_a + rng.normal(0.0, noise_a, t.size)
    enc = None
    if counts_per_rev:
        enc = np.floor((theta + encoder_offset) * counts_per_rev / TWO_PI)
    channels = {"time": t, "displacement": disp, "acceleration": acc}
    if enc is not None:
        channels["encoder"] = enc
    torque = None
    if noise_torque is not None:
        torque = press.response(theta, psi_dot=omega, psi_ddot=tdd).torque
        torque = np.reshape(torque, t.shape) + rng.normal(0.0, noise_torque, t.size)
        channels["torque"] = torque
    current = None
    if motor_constant is not None:
        crank = np.reshape(press.response(theta, psi_dot=omega, psi_ddot=tdd).torque, t.shape)
        current = crank / motor_constant + current_zero + rng.normal(0.0, noise_current, t.size)
        channels["current"] = current
    rec = Recording(
        "synthetic",
        t,
        displacement=disp,
        acceleration=acc,
        encoder=enc,
        counts_per_rev=counts_per_rev,
        torque=torque,
        current=current,
        channels=channels,
    )
    params = {
        "r": float(press.r),
        "l": float(press.l),
        "e": float(press.e),
        "gain": gain_s,
        "zero": zero_s,
        "phase": encoder_offset,
    }
    if motor_constant is not None:
        params.update(motor_constant=motor_constant, current_zero=current_zero)
    if stiffness is not None:
        params.update(compliance=1.0 / stiffness, stiffness=stiffness)
    return rec, Truth(
        theta,
        omega,
        tdd,
        rigid_s,
        rigid_a,
        vib,
        theta0,
        encoder_offset,
        params,
        None if stiffness is None else rigid_s - s,
    )


# ----- the source study's claim, a summary, the command line -----------------------------------
CLAIM_PCT = 5.0  # the source study: "deviations below 5 % compared to simulation data"


def claim_notes(
    press, comparisons: dict[str, SignalComparison] | None = None, motion: CrankMotion | None = None
) -> list[str]:
    """What the source study's "deviations below 5 %" means on each signal of this drive.

    The study names neither the norm (RMS or peak) nor the reference (peak, stroke, local
    value); here deviations are in % of the model's peak over the cycle.
    """
    stroke = float(press.stroke)
    theta = np.linspace(0, TWO_PI, 3601)
    s, s1, s2 = _model_s(press.geometry, theta, 2)
    w = float(press.omega)
    a_peak = float(np.max(np.abs(s2))) * w * w
    tol = CLAIM_PCT / 100
    phase = tol * float(np.max(s)) / float(np.max(np.abs(s1)))
    notes = [
        f"Displacement: 5 % of the model's peak is {1e3 * tol * float(np.max(s)):.2f} mm on a "
        f"{1e3 * stroke:.2f} mm stroke; a crank phase error of {math.degrees(phase):.1f} deg "
        f"alone stays below it (at the largest ds/dtheta), so a displacement within 5 % "
        f"says little about the model's acceleration.",
        f"Acceleration: 5 % of the model's peak |a| = {a_peak:.1f} m/s^2 at "
        f"{w * 30 / math.pi:.0f} rpm is {tol * a_peak:.2f} m/s^2; any frame or belt "
        f"vibration larger than that fails the claim although the rigid model (which has "
        f"none) is right about the rigid motion: compare the order harmonics for that.",
    ]
    if motion is not None and motion.source == "displacement":
        notes.append(
            "The crank motion was recovered from the displacement itself, so the "
            "displacement deviation is small by construction; an encoder is needed "
            "to test the displacement model independently."
        )
    for name, c in (comparisons or {}).items():
        ok = c.rms_pct.mean() < CLAIM_PCT
        okp = c.peak_pct.mean() < CLAIM_PCT
        notes.append(
            f"{name.capitalize()} of this recording: RMS deviation "
            f"{c.rms_pct.mean():.2f} % ({'below' if ok else 'above'} 5 %), peak "
            f"deviation {c.peak_pct.mean():.2f} % ({'below' if okp else 'above'} 5 %) "
            f"of the model's peak, largest at "
            f"{math.degrees(c.mean_worst_angle):.0f} deg after TDC."
        )
    return notes


#: channel of the spectrum -> (display unit, factor from SI) for the summary and the figures
SPECTRUM_DISPLAY: dict[str, tuple[str, float]] = {
    "acceleration": ("m/s^2", 1.0),
    "displacement": ("mm", 1e3),
}

#: calibrated parameter -> (label, display unit, factor from SI) for the report and summary
PARAMETER_DISPLAY: dict[str, tuple[str, str, float]] = {
    "e": ("offset e", "mm", 1e3),
    "l": ("rod length l", "mm", 1e3),
    "r": ("crank radius r", "mm", 1e3),
    "gain": ("potentiometer gain", "1", 1.0),
    "zero": ("potentiometer zero", "mm", 1e3),
    "phase": ("encoder phase to TDC", "deg", 180.0 / math.pi),
    "compliance": ("compliance of frame and drive 1/k", "µm/kN", 1e9),
    "stiffness": ("stiffness of frame and drive k", "kN/mm", 1e-6),
    "friction": ("friction factor on the study's coefficients", "1", 1.0),
    "flywheel": ("flywheel inertia", "kg·m²", 1.0),
    "torque_zero": ("torque sensor zero", "N·m", 1.0),
    "motor_constant": ("crank torque per motor current K", "N·m/A", 1.0),
    "current_zero": ("no-load current i₀", "A", 1.0),
}
#: SI unit of each calibrated parameter (validation.json)
PARAMETER_SI = {
    "e": "m",
    "l": "m",
    "r": "m",
    "gain": "1",
    "zero": "m",
    "phase": "rad",
    "compliance": "m/N",
    "stiffness": "N/m",
    "friction": "1",
    "flywheel": "kg*m^2",
    "torque_zero": "N*m",
    "motor_constant": "N*m/A",
    "current_zero": "A",
}


def _cal_json(cal: Calibration, study: dict[str, float] | None = None) -> dict:
    out = {
        k: {
            "value": cal.x[k],
            "stderr": cal.stderr[k],
            "ci95": list(cal.interval(k)),
            "unit": PARAMETER_SI[k],
            "fitted": True,
        }
        for k in cal.names
    }
    for k, v in cal.fixed.items():
        out[k] = {
            "value": v,
            "stderr": None,
            "ci95": None,
            "unit": PARAMETER_SI[k],
            "fitted": False,
        }
    for k, v in (study or {}).items():
        if k in out:
            out[k]["study"] = v
    return out


def validate(
    press,
    rec: Recording,
    knots_per_rev: int | str = "auto",
    calibration: bool = False,
    orders: int = 20,
    motor_constant: float | None = None,
) -> dict:
    """Everything at once: motion, comparison, spectrum, optional calibration (JSON-able).

    Keys starting with ``_`` hold the objects behind the figures (not JSON). With
    ``calibration`` and an encoder the displacement fit includes the compliance of the
    frame and drive when station 0 has a process load; a motor current channel is compared
    with the crank torque through ``motor_constant`` [N m/A] (fitted when ``None``).
    """
    motion = crank_motion(rec, press, knots_per_rev=knots_per_rev)
    comps = compare(rec, press, motion)
    current = None
    if rec.current is not None:
        comps["current"], current = compare_current(rec, press, motion, motor_constant)
    out: dict = {
        "recording": {
            "path": rec.path,
            "samples": len(rec),
            "fs": rec.fs,
            "duration": rec.duration,
            "channels": {k: rec.units.get(k, "") for k in rec.channels},
            "gaps": [{"sample": i, "line": ln, "lost": k} for i, k, ln in rec.gaps],
        },
        "motion": {
            "source": motion.source,
            "offset_deg": math.degrees(motion.offset),
            "mean_speed_rpm": motion.mean_speed * 30 / math.pi,
            "model_speed_rpm": float(press.omega) * 30 / math.pi,
            "cycles": len(motion.cycles),
            "knots_per_rev": motion.knots_per_rev,
            "speed_fluctuation": [float(x) for x in motion.speed_fluctuation()],
            "first_tdc_s": float(motion.tdc_times[0]) if len(motion.cycles) else None,
            "sensor_gain": motion.gain,
            "sensor_zero_mm": None if motion.zero is None else 1e3 * motion.zero,
            "fit_rms_mm": None if motion.residual is None else 1e3 * motion.residual,
        },
        "comparison": {
            k: {
                **c.summary(),
                "rms_pct_per_cycle": c.rms_pct.tolist(),
                "peak_pct_per_cycle": c.peak_pct.tolist(),
                "worst_angle_deg_per_cycle": np.degrees(c.worst_angle).tolist(),
            }
            for k, c in comps.items()
        },
        "claim": claim_notes(press, comps, motion),
        "notes": [
            f"{k} samples lost before sample index {i} (line {ln}): the file has no time "
            f"column; the samples after the gap are re-timed by the "
            f"{'encoder' if rec.encoder is not None else 'crank angle'}'s jump (the Welch "
            f"spectrum joins the samples across it)"
            for i, k, ln in rec.gaps
        ],
    }
    channel = (
        "acceleration"
        if rec.acceleration is not None
        else ("displacement" if rec.displacement is not None else None)
    )
    if channel == "displacement":
        out["notes"].append(
            "the harmonics and the residual spectrum are of the displacement: the recording "
            "has no acceleration channel (a vibration shows in it smaller by (2 pi f)^2)"
            + (
                f"; the crank motion was fitted to the same signal, so a residual below about "
                f"{motion.knots_per_rev / 2 * motion.mean_speed / TWO_PI:.3g} Hz "
                f"({motion.knots_per_rev // 2} crank orders) is partly taken up by the fitted "
                f"speed"
                if motion.source == "displacement"
                else ""
            )
        )
    if channel is not None:
        sp = spectrum(rec, press, motion, name=channel, orders=orders)
        out["spectrum"] = {
            "channel": channel,
            "unit": _SIGNAL_UNITS[channel],
            "crank_frequency_hz": sp.crank_frequency,
            "orders": sp.orders.tolist(),
            "measured": sp.measured.tolist(),
            "model": sp.model.tolist(),
            "model_constant_speed": sp.model_constant.tolist(),
            "dominant_hz": sp.dominant.tolist(),
            "model_harmonics_end_hz": sp.f_min,
            "residual_peak_hz": sp.residual_peak,
            "beyond_peak_hz": sp.beyond_peak,
            "beyond_rms": sp.beyond_rms,
            "residual_rms": sp.residual_rms,
        }
        out["_spectrum"] = sp
    study_values = {
        "e": float(press.e),
        "l": float(press.l),
        "r": float(press.r),
        "flywheel": float(press.masses.flywheel),
        "friction": 1.0,
        "gain": 1.0,
        "zero": 0.0,
        "compliance": 0.0,
    }
    cals: dict[str, Calibration] = {}
    angle = rec.encoder is not None or rec.angle is not None
    if calibration and not (angle and rec.displacement is not None):
        why = (
            "the recording has no displacement channel"
            if rec.displacement is None
            else "the recording has no encoder or crank-angle channel, and the crank angle "
            "recovered from the displacement cannot test the displacement it was fitted to"
        )
        out["notes"].append(
            f"calibration: the displacement calibration (e, l, sensor gain and "
            f"zero, encoder phase, compliance) is not done: {why}"
            + ("; the torque calibration is" if rec.torque is not None else "")
        )
    if calibration and angle and rec.displacement is not None:
        params = ("e", "l", "gain", "zero", "phase")
        if press.stations[0].load is not None:
            params += ("compliance",)
        cal = calibrate(rec, press, motion, params=params)
        cals["displacement"] = cal
        out["calibration"] = _cal_json(cal, study_values)
        out["calibration"]["_sigma"] = cal.sigma
        if "compliance" in cal.names:
            k, lo, hi = stiffness_interval(cal)
            out["calibration"]["stiffness"] = {
                "value": k,
                "stderr": None,
                "ci95": [lo, hi],
                "unit": "N/m",
                "fitted": True,
                "derived": "1 / compliance",
            }
    if calibration and rec.torque is not None:
        cal = calibrate_torque(rec, press, motion)
        cals["torque"] = cal
        out.setdefault("calibration", {}).update(_cal_json(cal, study_values))
    if current is not None:
        cals["current"] = current
        out["current"] = {
            "model": "i = T / K + i0",
            "sigma_a": current.sigma,
            "motor_constant_given": motor_constant is not None,
        }
        out.setdefault("calibration", {}).update(_cal_json(current))
    out["_motion"], out["_comparisons"], out["_calibrations"] = motion, comps, cals
    out["_press"], out["_recording"] = press, rec
    return out


def format_summary(res: dict) -> str:
    """The text the ``pressopt validate`` command prints."""
    m, rec = res["motion"], res["recording"]
    lines = [
        f"{rec['path']}: {rec['samples']} samples at {rec['fs']:.6g} Hz, "
        f"{rec['duration']:.3f} s, channels {list(rec['channels'])}",
        f"crank motion from the {m['source']}: {m['cycles']} complete cycles, mean speed "
        f"{m['mean_speed_rpm']:.2f} rpm (model {m['model_speed_rpm']:.2f} rpm), speed "
        f"fluctuation {np.mean(m['speed_fluctuation'] or [np.nan]):.4f}, "
        f"phase offset {m['offset_deg']:.3f} deg",
    ]
    lines += [f"  note: {n}" for n in res.get("notes", [])]
    for k, c in res["comparison"].items():
        lines.append(
            f"{k:>13}: RMS {c['rms_pct']:.2f} %, peak {c['peak_pct']:.2f} % of the "
            f"model's peak per cycle; mean cycle RMS {c['mean_rms_pct']:.2f} %, "
            f"largest at {c['worst_angle_deg']:.0f} deg; scatter {c['scatter_pct']:.2f} %"
        )
    if "spectrum" in res:
        s = res["spectrum"]
        ch = s.get("channel", "acceleration")
        u, k = SPECTRUM_DISPLAY[ch]
        h = ", ".join(
            f"{k * a:.3g}/{k * b:.3g}"
            for a, b in zip(s["measured"][:4], s["model"][:4], strict=True)
        )
        lines.append(
            f"     spectrum of the {ch}: crank {s['crank_frequency_hz']:.3f} Hz; "
            f"orders 1-4 measured/model {h} {u}; dominant "
            f"{[round(f, 1) for f in s['dominant_hz']]} Hz; residual peak "
            f"{s['residual_peak_hz']:.1f} Hz (above {s['model_harmonics_end_hz']:.1f} "
            f"Hz, RMS {k * s['residual_rms']:.3g} {u})"
        )
    if "calibration" in res:
        for k, v in res["calibration"].items():
            if k.startswith("_"):
                continue
            label, u, f = PARAMETER_DISPLAY[k]
            if not v.get("fitted", True):
                lines.append(f"  calibration: {k} = {f * v['value']:.6g} {u} (given)")
                continue
            lo, hi = v["ci95"]
            se = f" +- {f * v['stderr']:.2g}" if v.get("stderr") is not None else ""
            lines.append(
                f"  calibration: {k} = {f * v['value']:.6g}{se} {u} "
                f"(95 %: {f * lo:.6g} .. {f * hi:.6g})"
            )
    lines += [f"  source study: {n}" for n in res["claim"]]
    return "\n".join(lines)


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


def study_validation(
    study,
    recording: str | Path | None = None,
    counts_per_rev: float | None = None,
    knots_per_rev: int | str | None = None,
    calibration: bool | None = None,
    motor_constant: float | None = None,
    segment: int | None = None,
    retime_gaps: bool | None = None,
) -> dict:
    """:func:`validate` of the study's baseline against its ``[validation]`` recording.

    Arguments given override the study's settings; a ``recording`` given stands in for the
    study's (or for its absence: a ``[validation]`` table may hold only the sensor's
    settings). Raises :class:`StudyError` when the study names no recording and none is
    given.
    """
    cfg = getattr(study, "validation", None)
    if recording is None:
        recording = cfg.recording if cfg is not None else None
        if recording is None:
            raise StudyError(
                f"{study.path or '<study>'}: no recording: give one "
                f"(pressopt validate STUDY.toml RECORDING), or name it in the "
                f'study ([validation] recording = "bench.csv")'
            )
    if cfg is not None:
        counts_per_rev = counts_per_rev if counts_per_rev is not None else cfg.counts_per_rev
        knots_per_rev = knots_per_rev if knots_per_rev is not None else cfg.knots_per_rev
        calibration = calibration if calibration is not None else cfg.calibrate
        motor_constant = motor_constant if motor_constant is not None else cfg.motor_constant
        retime_gaps = retime_gaps if retime_gaps is not None else cfg.retime_gaps
    kpr = knots_per_rev if knots_per_rev is not None else "auto"
    if kpr != "auto":
        try:
            kpr = int(kpr)
        except ValueError:
            raise StudyError(f"knots per revolution: {kpr!r} is not an integer or 'auto'") from None
    press = study.press()
    rec = read_recording(
        recording, counts_per_rev=counts_per_rev, segment=segment, retime_gaps=bool(retime_gaps)
    )
    return validate(
        press, rec, knots_per_rev=kpr, calibration=bool(calibration), motor_constant=motor_constant
    )


def _finite(v):
    """A JSON-ready copy: numpy scalars to floats, a non-finite number to ``None`` (strict
    JSON; an unbounded stiffness interval ends in ``null``)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_finite(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


def cli_run(args) -> int:
    """``pressopt validate STUDY.toml [RECORDING]``: print the summary, write JSON and HTML."""
    import json

    from .study import load_study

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
    plain = _finite({k: v for k, v in res.items() if not k.startswith("_")})
    (out / "validation.json").write_text(json.dumps(plain, indent=1, allow_nan=False))
    written = [out / "validation.json"]
    if not args.no_report:
        written.append(write_validation_page(out / "validation.html", press, rec, res))
    print("wrote " + ", ".join(str(w) for w in written), file=sys.stderr)
    return 0


def _mean_by_angle(theta: Array, x: Array, n: int = 360) -> tuple[Array, Array]:
    """Mean of ``x`` in ``n`` crank-angle bins over [0, 2 pi) [deg, unit of x]."""
    k = np.floor(np.mod(theta, TWO_PI) / TWO_PI * n).astype(int) % n
    cnt = np.bincount(k, minlength=n)
    tot = np.bincount(k, weights=x, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = tot / cnt
    deg = (np.arange(n) + 0.5) * 360.0 / n
    ok = cnt > 0
    return deg[ok], m[ok]


def figure_list(res: dict) -> list[tuple[str, object, str]]:
    """The figures of a validation as ``(key, plotly figure, caption)``: overlays with their
    residuals, the crank speed, the harmonics and the spectrum, the residuals of the
    calibrations."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    press = res["_press"]
    motion, comps = res["_motion"], res["_comparisons"]
    cals = res.get("_calibrations", {})
    rec = res["_recording"]
    figs: list[tuple[str, object, str]] = []
    scale = {
        "displacement": (1e3, "mm"),
        "acceleration": (1.0, "m/s^2"),
        "torque": (1.0, "N m"),
        "current": (1.0, "A"),
    }
    model_name = {"current": "model: crank torque / K + i0"}
    for name, c in comps.items():
        k, unit = scale[name]
        deg = np.degrees(c.theta)
        fig = make_subplots(rows=2, cols=1, row_heights=[0.68, 0.32], vertical_spacing=0.16)
        for j in range(len(c.cycles)):
            fig.add_trace(
                go.Scatter(
                    x=deg,
                    y=k * c.measured[j],
                    mode="lines",
                    line=dict(width=0.6, color="rgba(31,119,180,0.35)"),
                    name="measured, each cycle",
                    legendgroup="cyc",
                    showlegend=j == 0,
                ),
                1,
                1,
            )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=k * c.measured.mean(0),
                name="measured, mean cycle",
                line=dict(color="#1f77b4"),
            ),
            1,
            1,
        )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=k * c.model.mean(0),
                name=model_name.get(name, "model at the measured speed"),
                line=dict(color="#d62728", dash="dash"),
            ),
            1,
            1,
        )
        fig.add_trace(
            go.Scatter(
                x=deg,
                y=100 * c.mean_deviation / c.peak,
                name="residual, mean cycle",
                line=dict(color="#2ca02c"),
            ),
            2,
            1,
        )
        for y in (-CLAIM_PCT, CLAIM_PCT):
            fig.add_hline(y=y, line=dict(color="grey", dash="dot"), row=2, col=1)
        fig.update_yaxes(title_text=f"{name} [{unit}]", row=1, col=1)
        fig.update_yaxes(title_text="residual [% of peak]", row=2, col=1)
        for row in (1, 2):
            fig.update_xaxes(
                title_text="crank angle from TDC [deg]", range=[0, 360], row=row, col=1
            )
        fig.update_layout(
            title=f"{name.capitalize()}: {len(c.cycles)} cycles against the model "
            f"(RMS {c.rms_pct.mean():.2f} %, peak {c.peak_pct.mean():.2f} %)",
            height=560,
            template="plotly_white",
        )
        what = {
            "current": "The motor current against the model's crank torque through the "
            "motor constant K (calibrated or given), no-load current removed; "
            "below, the residual."
        }.get(
            name,
            f"The measured {name} of each cycle, resampled to crank angle, against the "
            f"model at the measured crank motion; below, the residual of the mean cycle "
            f"with the source study's 5 % band.",
        )
        figs.append((name, fig, what))
    fig = go.Figure()
    grid = np.arange(360)
    for k in motion.cycles:
        tt = motion.time_at(TWO_PI * k + np.radians(grid))
        fig.add_trace(
            go.Scatter(x=grid, y=motion.speed(tt) * 30 / math.pi, mode="lines", name=f"cycle {k}")
        )
    fig.add_hline(
        y=float(press.omega) * 30 / math.pi,
        line=dict(dash="dash", color="grey"),
        annotation_text="model speed",
    )
    fig.update_layout(
        title=f"Crank speed recovered from the {motion.source}",
        height=380,
        xaxis_title="crank angle from TDC [deg]",
        yaxis_title="crank speed [rpm]",
        template="plotly_white",
    )
    figs.append(
        (
            "speed",
            fig,
            "The crank speed of each cycle, the derivative of the recovered crank angle.",
        )
    )
    sp = res.get("_spectrum")
    if sp is not None:
        u, k = SPECTRUM_DISPLAY[sp.name]
        fig = go.Figure(
            [
                go.Bar(x=sp.orders, y=k * sp.measured, name="measured"),
                go.Bar(x=sp.orders, y=k * sp.model, name="model at the measured speed"),
                go.Bar(x=sp.orders, y=k * sp.model_constant, name="model at constant mean speed"),
            ]
        )
        fig.update_layout(
            title=f"{sp.name.capitalize()} harmonics of the crank frequency (order analysis)",
            barmode="group",
            height=380,
            xaxis_title="crank order [1]",
            yaxis=dict(title=f"amplitude [{u}]", type="log"),
            template="plotly_white",
        )
        figs.append(
            (
                "harmonics",
                fig,
                "Amplitudes of the crank orders: the signal resampled to "
                "crank angle over whole cycles.",
            )
        )
        fig = go.Figure(
            [
                go.Scatter(x=sp.f, y=k * k * sp.psd, name="measured"),
                go.Scatter(x=sp.f, y=k * k * sp.residual_psd, name="measured - model"),
            ]
        )
        fig.add_vline(
            x=sp.f_min, line=dict(dash="dot", color="grey"), annotation_text="model harmonics end"
        )
        fig.add_vline(
            x=sp.residual_peak,
            line=dict(dash="dash", color="#d62728"),
            annotation_text=f"residual peak {sp.residual_peak:.1f} Hz",
        )
        psd_unit = "(m/s^2)^2" if u == "m/s^2" else f"{u}^2"
        fig.update_layout(
            title=f"{sp.name.capitalize()} spectrum (Welch, Hann window)",
            height=420,
            xaxis_title="frequency [Hz]",
            yaxis=dict(title=f"PSD [{psd_unit}/Hz]", type="log"),
            template="plotly_white",
        )
        figs.append(
            (
                "spectrum",
                fig,
                f"Welch spectra of the {sp.name} and of its residual: "
                f"what lies above the model's harmonics is vibration the "
                f"rigid model does not contain.",
            )
        )
    cal = cals.get("displacement")
    if cal is not None and cal.residual is not None:
        th = motion.angle(rec.t)
        fig = go.Figure()
        if "compliance" in cal.names:
            load = slide_load(press, motion, rec.t)
            defl = -cal.x["compliance"] * cal.x["gain"] * load
            d0, r0 = _mean_by_angle(th, cal.residual + defl)
            fig.add_trace(
                go.Scatter(
                    x=d0,
                    y=1e6 * r0,
                    mode="markers",
                    marker=dict(size=4, color="#7f7f7f"),
                    name="measured - calibrated rigid model",
                )
            )
            dl, pl = _mean_by_angle(th, defl)
            fig.add_trace(
                go.Scatter(
                    x=dl,
                    y=1e6 * pl,
                    name="fitted deflection -P/k",
                    line=dict(color="#9467bd", width=2.5),
                )
            )
            title = (
                f"Displacement under load: the slide stops short by up to "
                f"{1e6 * float(np.max(-defl)):.0f} µm (k = "
                f"{1e-6 / cal.x['compliance']:.0f} kN/mm)"
                if cal.x["compliance"] > 0
                else "Displacement under load: no deflection the recording can tell"
            )
            caption = (
                "Mean displacement residual over the cycles (1 deg bins) of the "
                "calibrated drive without its deflection (dots), the fitted deflection "
                "of frame and drive under the slide load P (line), and the residual "
                "left after the calibration."
            )
        else:
            d0, r0 = _mean_by_angle(th, cal.start_residual)
            fig.add_trace(
                go.Scatter(x=d0, y=1e6 * r0, name="before calibration", line=dict(color="#7f7f7f"))
            )
            title = "Displacement residual before and after the calibration"
            caption = (
                "Mean displacement residual over the cycles (1 deg bins) before and "
                "after the least-squares calibration."
            )
        d1, r1 = _mean_by_angle(th, cal.residual)
        fig.add_trace(
            go.Scatter(
                x=d1, y=1e6 * r1, name="after calibration", line=dict(color="#2ca02c", width=1)
            )
        )
        fig.update_layout(
            title=title + f"; residual RMS {1e6 * cal.sigma:.1f} µm",
            height=420,
            xaxis=dict(title="crank angle from TDC [deg]", range=[0, 360]),
            yaxis_title="measured - model [µm]",
            template="plotly_white",
        )
        figs.append(("calibration", fig, caption))
    return figs


def validation_figures(press, rec: Recording, res: dict) -> list:
    """Plotly figures of a validation (:func:`figure_list` without keys and captions)."""
    res = {"_press": press, "_recording": rec, **res}
    return [f for _, f, _ in figure_list(res)]


def write_validation_page(path: str | Path, press, rec: Recording, res: dict) -> Path:
    """One self-contained HTML page of a validation (plotly.js embedded)."""
    from html import escape

    path = Path(path)
    figs = validation_figures(press, rec, res)
    parts = [
        f"<h1>Validation: {escape(Path(rec.path).name)}</h1>",
        "<pre>" + escape(format_summary(res)) + "</pre>",
        "<h2>The source study's claim</h2><ul>"
        + "".join(f"<li>{escape(n)}</li>" for n in res["claim"])
        + "</ul>",
    ]
    for j, fig in enumerate(figs):
        parts.append(fig.to_html(full_html=False, include_plotlyjs=(j == 0)))
    path.write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>pressopt "
        "validation</title><style>body{font-family:sans-serif;max-width:1100px;"
        "margin:auto}pre{white-space:pre-wrap}</style></head><body>"
        + "\n".join(parts)
        + "</body></html>"
    )
    return path
