"""Test-bench recordings: channels and units, the CSV and LabVIEW (``.lvm``) readers and
writers, and the detection of lost samples."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy  # its submodules load on first use (scipy's lazy loading)

from .._typing import Array
from ..errors import StudyError
from ..units import TWO_PI, UNITS, G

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
    """The units, sorted, that a channel of ``dimension`` (its SI unit, e.g. ``"m"``) may
    be written in."""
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
        """Time from the first sample to the last [s]."""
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
        The CSV or ``.lvm`` file.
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
