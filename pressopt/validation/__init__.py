"""Validation against measurements: read a test-bench recording, align it with the model,
compare cycle by cycle, analyse the spectrum and calibrate a few parameters.

The source study validated its model on a bench (a linear potentiometer on the slide, a
piezoelectric accelerometer, an NI USB-6009 board, LabVIEW) and reports "deviations below
5 %". This package makes that claim checkable for any drive pressopt models:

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

from .calibrate import Calibration, calibrate, calibrate_torque, compare_current, stiffness_interval
from .compare import (
    SignalComparison,
    Spectrum,
    compare,
    model_harmonics,
    model_signals,
    slide_load,
    spectrum,
)
from .motion import CrankMotion, crank_motion
from .recording import (
    Recording,
    RecordingError,
    angle_jumps,
    displacement_jumps,
    read_recording,
    write_csv,
    write_lvm,
)
from .summary import format_summary, study_validation, validate
from .synthetic import Truth, synthetic_recording

__all__ = [
    "RecordingError",
    "Recording",
    "read_recording",
    "write_csv",
    "write_lvm",
    "angle_jumps",
    "displacement_jumps",
    "CrankMotion",
    "crank_motion",
    "SignalComparison",
    "compare",
    "model_signals",
    "Spectrum",
    "spectrum",
    "model_harmonics",
    "slide_load",
    "Calibration",
    "calibrate",
    "calibrate_torque",
    "compare_current",
    "stiffness_interval",
    "Truth",
    "synthetic_recording",
    "study_validation",
    "validate",
    "format_summary",
]
