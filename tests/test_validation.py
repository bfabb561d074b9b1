"""Validation against measurements: reading, crank-motion recovery, comparison, spectrum,
calibration. The recordings are synthetic, made from the model with known sensors, motion
and vibration (pressopt.validation.synthetic_recording), so every figure has a truth."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from browser import DevTools, chromium, console_errors, needs_chromium, open_report
from helpers import plotly_specs

from pressopt.errors import StudyError
from pressopt.model.press import Press
from pressopt.validation import (
    Recording,
    RecordingError,
    calibrate,
    compare,
    crank_motion,
    model_harmonics,
    read_recording,
    spectrum,
    synthetic_recording,
    write_csv,
)

ROOT = Path(__file__).resolve().parents[1]
W = 250 * math.pi / 30  # the study's baseline speed, 250 rpm
BASE = Press(r=0.050, l=0.200, e=0.006, omega=W)  # MODEL.md baseline
FS = 2000.0
RES = (180.0, 0.02, 5.0)  # damped frame mode struck at each BDC: Hz, damping ratio, m/s^2
GAIN_S, ZERO_S, GAIN_A, ZERO_A = 1.02, 3e-3, 0.97, 0.5


@pytest.fixture(scope="module")
def bench():
    """12 revolutions, displacement and acceleration only (no encoder)."""
    rec, truth = synthetic_recording(
        BASE,
        duration=12 * 0.24,
        fs=FS,
        fluctuation=0.04,
        theta0=0.7,
        noise_s=5e-5,
        noise_a=0.2,
        gain_s=GAIN_S,
        zero_s=ZERO_S,
        gain_a=GAIN_A,
        zero_a=ZERO_A,
        resonance=RES,
        seed=1,
    )
    return rec, truth, crank_motion(rec, BASE)


@pytest.fixture(scope="module")
def bench_encoder():
    rec, truth = synthetic_recording(
        BASE,
        duration=12 * 0.24,
        fs=FS,
        fluctuation=0.04,
        theta0=0.7,
        noise_s=5e-5,
        noise_a=0.2,
        gain_s=GAIN_S,
        zero_s=ZERO_S,
        gain_a=GAIN_A,
        zero_a=ZERO_A,
        resonance=RES,
        counts_per_rev=4096,
        encoder_offset=0.4,
        seed=2,
    )
    return rec, truth, crank_motion(rec, BASE)


def _interior(rec, motion, margin=0.1):
    """Samples at least ``margin`` revolutions from either end (the spline's free ends)."""
    T = 2 * math.pi / motion.mean_speed
    return (rec.t > rec.t[0] + margin * T) & (rec.t < rec.t[-1] - margin * T)


# ----- crank motion ----------------------------------------------------------------------------
def test_motion_from_displacement_recovers_phase_and_speed(bench):
    rec, truth, m = bench
    assert m.source == "displacement"
    i = _interior(rec, m)
    # tolerances: 0.2 deg in angle, 0.5 % RMS in speed, with 0.05 mm of potentiometer noise
    assert np.max(np.abs(m.angle(rec.t) - truth.theta)[i]) < math.radians(0.2)
    err = (m.speed(rec.t) - truth.omega)[i]
    assert np.sqrt(np.mean(err**2)) < 5e-3 * W
    assert m.mean_speed == pytest.approx(np.mean(truth.omega), rel=1e-3)
    # the speed fluctuation (coefficient 0.04 in every cycle) and the phase at t = 0
    assert np.mean(m.speed_fluctuation()) == pytest.approx(0.04, abs=0.005)
    assert m.offset == pytest.approx(truth.theta0, abs=0.01)
    assert m.gain == pytest.approx(GAIN_S, abs=1e-3)
    assert m.zero == pytest.approx(ZERO_S, abs=2e-5)
    assert m.residual == pytest.approx(5e-5, rel=0.1)  # the fit leaves the sensor noise


def test_motion_from_encoder_finds_the_offset_to_tdc(bench_encoder):
    rec, truth, m = bench_encoder
    assert m.source == "encoder"
    assert m.offset == pytest.approx(truth.encoder_offset, abs=1e-3)
    i = _interior(rec, m)
    assert np.max(np.abs(m.angle(rec.t) - truth.theta)[i]) < 2e-3
    err = (m.speed(rec.t) - truth.omega)[i]
    assert np.sqrt(np.mean(err**2)) < 5e-3 * W
    assert len(m.cycles) == 11
    np.testing.assert_allclose(np.diff(m.tdc_times).mean(), 2 * math.pi / W, rtol=2e-3)


# ----- comparison ------------------------------------------------------------------------------
def test_displacement_deviation_is_the_sensor_gain(bench_encoder):
    """With an encoder the displacement comparison is independent of the fit: a 2 % gain
    leaves a deviation of 0.02 (s - mean s), whose RMS is known."""
    rec, truth, m = bench_encoder
    c = compare(rec, BASE, m)["displacement"]
    s = truth.displacement
    expected = 100 * np.sqrt(np.mean(((GAIN_S - 1) * (s - s.mean())) ** 2)) / BASE.stroke
    assert c.mean_rms_pct == pytest.approx(expected, abs=0.03)
    assert c.rms_pct.mean() == pytest.approx(np.hypot(expected, 100 * 5e-5 / BASE.stroke), abs=0.03)
    # the mean cycle's deviation has the shape of the model's s about its mean
    model = c.model.mean(axis=0)
    assert np.corrcoef(c.mean_deviation, model - model.mean())[0, 1] > 0.99
    assert c.zero == pytest.approx(ZERO_S + (GAIN_S - 1) * s.mean(), abs=2e-5)
    assert c.scatter_pct < 0.1  # only the noise differs between cycles


def test_acceleration_deviation_shows_the_resonance_at_bdc(bench):
    rec, truth, m = bench
    c = compare(rec, BASE, m)["acceleration"]
    a = truth.acceleration
    peak = np.max(np.abs(a))
    assert c.peak == pytest.approx(peak, rel=0.01)
    # truth of the deviation: gain error, the ringing and the noise (sensor zero removed)
    dev = (GAIN_A - 1) * a + GAIN_A * truth.resonance
    dev = dev - dev.mean()
    expected = 100 * np.sqrt(np.mean(dev**2) + 0.2**2) / peak
    assert c.rms_pct.mean() == pytest.approx(expected, rel=0.1)
    # the mode is struck at BDC and peaks a quarter period of 180 Hz later
    worst = math.degrees(BASE.geometry.theta_bdc + W / (4 * RES[0]))
    assert abs(math.degrees(c.mean_worst_angle) - worst) < 3.0
    assert c.mean_peak_pct == pytest.approx(100 * GAIN_A * RES[2] / peak, rel=0.15)
    assert c.zero == pytest.approx(ZERO_A, abs=0.05)


# ----- spectrum --------------------------------------------------------------------------------
def test_model_harmonics_match_the_series_of_the_inline_crank_slider():
    """a / (r w^2) = cos(th) + (lam + lam^3/4) cos(2 th) + ... (binomial series of the rod
    term; next term 15 lam^5 / 128), lam = r / l; the crank term holds no other order."""
    p = Press(r=0.05, l=0.2, e=0.0, omega=W)
    h = model_harmonics(p, orders=6) / (0.05 * W**2)
    lam = 0.25
    assert h[0] == pytest.approx(1.0, abs=1e-12)
    assert h[1] == pytest.approx(lam + lam**3 / 4, abs=2e-4)
    assert h[2] == pytest.approx(0.0, abs=1e-12)  # odd orders vanish without offset
    assert h[3] == pytest.approx(lam**3 / 4 + 3 * lam**5 / 16, rel=0.05)


def test_harmonics_and_resonance_in_the_spectrum(bench):
    rec, truth, m = bench
    sp = spectrum(rec, BASE, m, orders=10)
    assert sp.crank_frequency == pytest.approx(W / (2 * math.pi), rel=1e-3)
    # orders 1 and 2 carry the rigid motion: measured / model = the accelerometer gain
    np.testing.assert_allclose(sp.measured[:2] / sp.model[:2], GAIN_A, rtol=0.01)
    # the closed form at the mean speed misses what the 4 % speed fluctuation adds to
    # order 2 (w^2 and theta_ddot modulated once a revolution, about 10 %): the model is
    # evaluated at the measured speed for that reason
    assert sp.model[0] == pytest.approx(sp.model_constant[0], rel=0.01)
    assert sp.measured[1] / sp.model_constant[1] - 1 > 0.05
    df = sp.f[1] - sp.f[0]
    assert abs(sp.residual_peak - RES[0]) <= 2 * df + 1.0
    assert abs(sp.beyond_peak - RES[0]) <= 2 * df + 1.0
    assert sp.f_min < RES[0]
    assert np.any(np.abs(sp.dominant - RES[0]) <= 2 * df + 1.0)
    assert np.any(np.abs(sp.dominant - sp.crank_frequency) <= df)
    # the residual holds the ringing (the sensor gain error on the harmonics is below it)
    res = GAIN_A * truth.resonance
    assert sp.residual_rms > 0.8 * np.sqrt(np.mean((res - res.mean()) ** 2))


def test_without_resonance_no_residual_peak_at_180_hz():
    rec, _ = synthetic_recording(BASE, duration=12 * 0.24, fs=FS, noise_a=0.2, seed=3)
    sp = spectrum(rec, BASE, crank_motion(rec, BASE), orders=10)
    band = (sp.f > 170) & (sp.f < 190)
    white = 0.2**2 * 2 / FS  # one-sided PSD of the noise [(m/s^2)^2/Hz]
    assert np.max(sp.residual_psd[band]) < 5 * white


# ----- calibration -----------------------------------------------------------------------------
def test_calibration_recovers_drive_and_sensor_within_confidence_intervals():
    true = Press(r=0.050, l=0.210, e=0.004, omega=W)  # the prototype as built
    rec, truth = synthetic_recording(
        true,
        duration=8 * 0.24,
        fs=FS,
        fluctuation=0.04,
        noise_s=5e-5,
        gain_s=GAIN_S,
        zero_s=ZERO_S,
        counts_per_rev=4096,
        encoder_offset=0.4,
        seed=4,
    )
    cal = calibrate(rec, BASE)  # starts from the drawing: l 200 mm, e 6 mm
    assert cal.success
    for name in cal.names:
        lo, hi = cal.interval(name, 0.997)  # 3 sigma
        assert lo <= truth.params[name] <= hi, (name, cal.x[name], cal.stderr[name])
    assert cal.stderr["e"] < 1e-4 and cal.stderr["l"] < 2e-4  # well below a millimetre
    assert cal.sigma == pytest.approx(5e-5, rel=0.1)


# ----- files -----------------------------------------------------------------------------------
def test_csv_round_trip_with_units_and_encoder(tmp_path, bench_encoder):
    rec, truth, _ = bench_encoder
    path = write_csv(
        tmp_path / "r.csv",
        rec.t,
        {
            "displacement": (rec.displacement, "mm"),
            "acceleration": (rec.acceleration, "g"),  # written in g
            "encoder": (rec.encoder, "count"),
        },
        meta={"counts_per_rev": 4096},
        digits=9,
    )
    back = read_recording(path)
    np.testing.assert_allclose(back.displacement, rec.displacement, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(back.acceleration, rec.acceleration, rtol=1e-8)
    assert back.counts_per_rev == 4096
    assert back.fs == pytest.approx(FS)
    assert back.units["displacement"] == "mm"


def test_csv_with_a_units_row(tmp_path):
    p = tmp_path / "u.csv"
    p.write_text(
        "Time;Slide position;Crank angle\ns;mm;deg\n0;0;0\n0.01;1;90\n0.02;2;180\n"
        "0.03;1;270\n0.04;0;360\n"
    )
    rec = read_recording(p)
    np.testing.assert_allclose(rec.displacement, [0, 1e-3, 2e-3, 1e-3, 0])
    np.testing.assert_allclose(rec.angle, np.radians([0, 90, 180, 270, 360]))


LVM = """LabVIEW Measurement\t
Writer_Version\t2
Reader_Version\t2
Separator\tTab
Decimal_Separator\t{dec}
Multi_Headings\tNo
X_Columns\t{xcol}
Time_Pref\tRelative
Operator\tbench
***End_of_Header***\t

Channels\t2\t
Samples\t5\t5\t
Y_Unit_Label\tmm\tm/s^2\t
X_Dimension\tTime\tTime\t
X0\t0.0000000000000000E+0\t0.0000000000000000E+0\t
Delta_X\t0{dec}0005\t0{dec}0005\t
***End_of_Header***\t\t\t
X_Value\tDisplacement\tAcceleration\tComment
"""


@pytest.mark.parametrize("dec, xcol", [(".", "One"), (",", "No")])
def test_lvm(tmp_path, dec, xcol):
    rows = []
    for k in range(5):
        x = f"{k * 0.0005:.4f}" if xcol == "One" else ""
        rows.append("\t".join([x, f"{k * 0.5:.2f}", f"{k - 2:.1f}"]).replace(".", dec) + "\t")
    p = tmp_path / "bench.lvm"
    p.write_text(LVM.format(dec=dec, xcol=xcol) + "\n".join(rows) + "\n")
    rec = read_recording(p)
    np.testing.assert_allclose(rec.t, np.arange(5) * 0.0005)
    np.testing.assert_allclose(rec.displacement, np.arange(5) * 0.5e-3)
    np.testing.assert_allclose(rec.acceleration, np.arange(5) - 2.0)
    assert rec.fs == pytest.approx(2000.0)


HEAD = "time [s], displacement [mm], acceleration [m/s^2]\n"


@pytest.mark.parametrize(
    "body, line, words",
    [
        ("0,1,2\n0.001,1,2\n0.002,1\n0.003,1,2\n", 4, "acceleration"),  # missing column
        ("0,1,2\n0.001,1,2\n0.0005,1,2\n0.002,1,2\n", 4, "not increasing"),
        ("0,1,2\n0.001,1,2\n0.002,1,2\n0.004,1,2\n0.005,1,2\n", 5, "gap"),
        ("0,1,2\n0.001,1,x2\n0.002,1,2\n0.003,1,2\n", 3, "'x2' is not a number"),
        ("0,1,2\n0.001,1,nan\n0.002,1,2\n0.003,1,2\n", 3, "not a finite"),
    ],
)
def test_file_errors_name_the_line(tmp_path, body, line, words):
    p = tmp_path / "bad.csv"
    p.write_text(HEAD + body)
    with pytest.raises(RecordingError, match=f"line {line}: .*{words}") as exc:
        read_recording(p)
    assert "bad.csv" in str(exc.value)


def test_unknown_unit_and_missing_channels(tmp_path):
    p = tmp_path / "u.csv"
    p.write_text("time [s], displacement [furlong]\n0,1\n0.1,2\n0.2,3\n0.3,4\n")
    with pytest.raises(RecordingError, match=r"line 1: unknown unit 'furlong'.*known: .*mm"):
        read_recording(p)
    p.write_text("time [s], temperature [degC]\n0,1\n0.1,2\n0.2,3\n0.3,4\n")
    with pytest.raises(RecordingError, match="no slide displacement"):
        read_recording(p)
    p.write_text("time [s], encoder [count]\n0,1\n0.1,2\n0.2,3\n0.3,4\n")
    with pytest.raises(RecordingError, match="counts per revolution"):
        read_recording(p)


def test_bench_example_file():
    """studies/recordings/bench.csv (make_bench.py): encoder index 20 deg after TDC."""
    path = ROOT / "studies" / "recordings" / "bench.csv"
    assert path.stat().st_size < 200_000
    rec = read_recording(path)
    m = crank_motion(rec, BASE)
    assert m.offset == pytest.approx(math.radians(-20.0), abs=1e-3)
    assert np.mean(m.speed_fluctuation()) == pytest.approx(0.04, abs=0.005)
    c = compare(rec, BASE, m)
    assert c["displacement"].mean_rms_pct < 1.0  # a 1 % potentiometer gain
    assert abs(spectrum(rec, BASE, m).residual_peak - 180.0) < 6.0


def test_inverted_sensor_reading_the_height():
    """A potentiometer mounted to read the height (up) instead of s (down)."""
    rec, truth = synthetic_recording(
        BASE, duration=6 * 0.24, fs=FS, gain_s=-1.0, zero_s=0.1, seed=5
    )
    m = crank_motion(rec, BASE)
    assert m.gain == pytest.approx(-1.0, abs=1e-3)
    i = _interior(rec, m)
    assert np.max(np.abs(m.angle(rec.t) - truth.theta)[i]) < math.radians(0.2)
    assert compare(rec, BASE, m)["displacement"].rms_pct.mean() < 0.1


def test_validate_command(tmp_path, capsys):
    from pressopt.app.cli import main

    rc = main(
        [
            "validate",
            str(ROOT / "studies" / "paper.toml"),
            str(ROOT / "studies" / "recordings" / "bench.csv"),
            "--calibrate",
            "-o",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "crank motion from the encoder" in out and "residual peak 179" in out
    assert "calibration: phase = " in out
    import json

    res = json.loads((tmp_path / "validation.json").read_text())
    assert res["comparison"]["acceleration"]["cycles"] == 3
    phase = res["calibration"]["phase"]  # the encoder index, 20 deg after TDC
    assert abs(phase["value"] - math.radians(-20.0)) < 3 * phase["stderr"] + 1e-4
    assert (tmp_path / "validation.html").stat().st_size > 10_000


def test_validate_command_names_the_bad_line(tmp_path, capsys):
    from pressopt.app.cli import main

    bad = tmp_path / "bad.csv"
    bad.write_text(HEAD + "0,1,2\n0.001,1,2\n0.0005,1,2\n0.002,1,2\n")
    assert main(["validate", str(ROOT / "studies" / "paper.toml"), str(bad)]) == 2
    assert "bad.csv, line 4: time is not increasing" in capsys.readouterr().err


def test_large_fluctuation_with_a_third_order_term():
    """18 % once a revolution plus 3 % three times a revolution (three stations' loads; the
    paper's press with a 0.5 kW motor fluctuates by about 19 % in pressopt.model.forward): the
    recovered speed follows, and the acceleration model at the measured speed stays within
    the accelerometer noise (0.2 m/s^2 = 0.47 % of the peak)."""
    rec, truth = synthetic_recording(
        BASE, duration=12 * 0.24, fs=FS, fluctuation=0.18, speed_harmonics=((3, 0.03, 1.0),), seed=6
    )
    m = crank_motion(rec, BASE)
    i = _interior(rec, m)
    err = (m.speed(rec.t) - truth.omega)[i]
    assert np.sqrt(np.mean(err**2)) < 5e-3 * W
    true_delta = (truth.omega.max() - truth.omega.min()) / W
    assert np.mean(m.speed_fluctuation()) == pytest.approx(true_delta, abs=0.01)
    assert compare(rec, BASE, m)["acceleration"].rms_pct.mean() < 0.8


@pytest.mark.slow
def test_calibration_intervals_cover_the_truth():
    """Over 20 noise draws the 95 % intervals hold the true values about 95 % of the time
    (at least 16 of 20: binomial, P(X < 16) = 1.6 % at p = 0.95)."""
    true = Press(r=0.050, l=0.210, e=0.004, omega=W)
    hits = dict.fromkeys(("e", "l", "gain", "zero", "phase"), 0)
    for seed in range(20):
        rec, truth = synthetic_recording(
            true,
            duration=3 * 0.24,
            fs=FS,
            noise_s=5e-5,
            gain_s=GAIN_S,
            zero_s=ZERO_S,
            counts_per_rev=4096,
            encoder_offset=0.4,
            seed=100 + seed,
        )
        cal = calibrate(rec, BASE)
        for name in hits:
            lo, hi = cal.interval(name, 0.95)
            hits[name] += lo <= truth.params[name] <= hi
    assert min(hits.values()) >= 16, hits


def test_crank_angle_channel(tmp_path):
    rec, truth = synthetic_recording(BASE, duration=4 * 0.24, fs=FS, seed=8)
    path = write_csv(
        tmp_path / "a.csv",
        rec.t,
        {
            "crank angle": (np.mod(truth.theta - 0.3, 2 * np.pi), "deg"),
            "acceleration": (rec.acceleration, "m/s^2"),
        },
        digits=9,
    )
    back = read_recording(path)
    m = crank_motion(back, BASE, offset=-0.3)  # the sensor reads 0.3 rad short of TDC's
    assert m.source == "angle"
    i = _interior(back, m)
    assert np.max(np.abs(m.angle(back.t) - truth.theta)[i]) < 1e-4
    assert len(compare(back, BASE, m)) == 1  # acceleration only


def test_motion_needs_an_angle_or_a_displacement():
    rec, _ = synthetic_recording(BASE, duration=4 * 0.24, fs=FS)
    rec.displacement = None
    with pytest.raises(RecordingError, match="needs an encoder, a crank-angle or a displacement"):
        crank_motion(rec, BASE)
    short, _ = synthetic_recording(BASE, duration=0.3, fs=FS)
    with pytest.raises(RecordingError, match="revolutions recorded"):
        crank_motion(short, BASE)


def test_crank_torque_against_the_inverse_dynamics_at_the_measured_speed():
    """The paper study's drive (three stations with loads, masses, friction, flywheel): a
    crankshaft torque sensor (noise 2 N m) against Press.response at the measured motion.
    The blanking breakthrough is steep in angle, so the peak deviation sits there."""
    from pressopt.study import load_study

    press = load_study(ROOT / "studies" / "paper.toml").press()
    rec, _ = synthetic_recording(
        press,
        duration=6 * 0.24,
        fs=FS,
        fluctuation=0.08,
        noise_torque=2.0,
        counts_per_rev=4096,
        seed=9,
    )
    c = compare(rec, press, crank_motion(rec, press))["torque"]
    assert c.unit == "N*m"
    assert c.rms_pct.mean() < 1.0
    assert np.median(np.abs(c.deviation)) < 2.0 * 2.0  # within twice the noise, mostly


def test_bench_example_lvm_without_encoder():
    """studies/recordings/bench.lvm: the same run, analogue channels only; the crank motion
    comes from the displacement (crank 0.5 rad after TDC at t = 0)."""
    path = ROOT / "studies" / "recordings" / "bench.lvm"
    assert path.stat().st_size < 200_000
    rec = read_recording(path)
    assert rec.fs == pytest.approx(FS) and rec.encoder is None
    m = crank_motion(rec, BASE)
    assert m.source == "displacement"
    assert m.offset == pytest.approx(0.5, abs=0.01)
    assert m.gain == pytest.approx(1.01, abs=2e-3)
    assert np.mean(m.speed_fluctuation()) == pytest.approx(0.04, abs=0.006)
    csv = read_recording(ROOT / "studies" / "recordings" / "bench.csv")
    np.testing.assert_allclose(rec.displacement, csv.displacement, rtol=1e-5)


def test_torque_calibration_finds_friction_and_flywheel():
    """The prototype has 1.5 x the study's friction and a 0.5 kg m^2 flywheel (study: 0.35)."""
    from dataclasses import replace

    from pressopt.study import load_study
    from pressopt.validation import calibrate_torque

    press = load_study(ROOT / "studies" / "paper.toml").press()
    fr = press.friction
    coef = ("main_bearing", "crank_pin", "wrist_pin", "guide")
    true = press.with_(
        friction=replace(fr, **{c: 1.5 * getattr(fr, c) for c in coef}),
        masses=replace(press.masses, flywheel=0.5),
    )
    rec, _ = synthetic_recording(
        true,
        duration=6 * 0.24,
        fs=FS,
        fluctuation=0.08,
        noise_torque=2.0,
        counts_per_rev=4096,
        seed=3,
    )
    cal = calibrate_torque(rec, press)
    for name, value in {"friction": 1.5, "flywheel": 0.5, "torque_zero": 0.0}.items():
        lo, hi = cal.interval(name, 0.997)
        assert lo <= value <= hi, (name, cal.x[name], cal.stderr[name])
    assert cal.stderr["friction"] < 0.05 and cal.stderr["flywheel"] < 0.005


def test_noisy_potentiometer_gets_a_stiffer_spline():
    """0.5 mm of noise: with 12 knots a revolution the speed error is 1.2 % RMS and the
    fluctuation reads 0.08 instead of 0.04; the BIC choice keeps both near the truth."""
    rec, truth = synthetic_recording(BASE, duration=12 * 0.24, fs=FS, noise_s=5e-4, seed=1)
    m = crank_motion(rec, BASE)
    assert m.knots_per_rev <= 6
    i = _interior(rec, m)
    err = (m.speed(rec.t) - truth.omega)[i]
    assert np.sqrt(np.mean(err**2)) < 5e-3 * W
    assert np.mean(m.speed_fluctuation()) == pytest.approx(0.04, abs=0.01)
    fine = crank_motion(rec, BASE, knots_per_rev=12)
    assert np.mean(fine.speed_fluctuation()) > 0.06


# ----- compliance, motor current, multi-segment files, the study key, the report ---------------
def _paper_press():
    from pressopt.study import load_study

    return load_study(ROOT / "studies" / "paper.toml").press()  # masses, friction, 3 loads


@pytest.fixture(scope="module")
def loaded():
    """The study's press (three stations' loads) with a 200 kN/mm frame and drive, an LVDT
    (0.01 mm noise), a 4096-count encoder and a motor current of T / 6 N m/A + 3 A."""
    press = _paper_press()
    rec, truth = synthetic_recording(
        press,
        duration=6 * 0.24,
        fs=FS,
        fluctuation=0.04,
        theta0=0.7,
        noise_s=1e-5,
        noise_a=0.2,
        gain_s=1.01,
        zero_s=1e-3,
        counts_per_rev=4096,
        encoder_offset=0.3,
        stiffness=2e8,
        motor_constant=6.0,
        current_zero=3.0,
        noise_current=0.2,
        seed=11,
    )
    return press, rec, truth, crank_motion(rec, press)


def test_compliance_calibration_recovers_the_stiffness(loaded):
    from pressopt.validation import slide_load, stiffness_interval

    press, rec, truth, m = loaded
    # the deflection is P / k with P the drive's pull on the slide: 8 kN of piercing -> 40 um
    P = slide_load(press, m, rec.t)
    assert 7e3 < P.max() < 9e3
    assert truth.deflection.max() == pytest.approx(P.max() / 2e8, rel=0.02)
    cal = calibrate(rec, press, m, params=("e", "l", "gain", "zero", "phase", "compliance"))
    for k in ("e", "l", "gain", "zero", "phase", "compliance"):
        lo, hi = cal.interval(k, 0.999)
        assert lo < truth.params[k] < hi, (k, cal.x[k], cal.stderr[k], truth.params[k])
    assert cal.x["compliance"] == pytest.approx(5e-9, rel=0.15)
    k, lo, hi = stiffness_interval(cal)
    assert lo < 2e8 < hi and k == pytest.approx(2e8, rel=0.15)
    # the residual keeps only the sensor noise; the rigid model leaves the deflection
    assert cal.sigma == pytest.approx(1e-5, rel=0.15)
    rigid = calibrate(rec, press, m, params=("e", "l", "gain", "zero", "phase"))
    # the deflection acts near BDC only: the rigid fit's extra sum of squares is what tells
    extra = (np.sum(rigid.residual**2) - np.sum(cal.residual**2)) / cal.sigma**2
    assert extra > 50  # ~ (c / se(c))^2: chi-square with one degree of freedom would be ~ 1


def test_a_rigid_drive_calibrates_to_an_unbounded_stiffness():
    from pressopt.validation import stiffness_interval

    press = _paper_press()
    rec, _ = synthetic_recording(
        press, duration=4 * 0.24, fs=FS, noise_s=1e-5, counts_per_rev=4096, seed=12
    )
    cal = calibrate(rec, press, params=("gain", "zero", "phase", "compliance"))
    lo, hi = cal.interval("compliance")
    assert lo < 0.0 < hi  # no compliance the recording can tell
    assert hi < 2e-9  # but stiffer than 500 kN/mm
    assert stiffness_interval(cal)[2] == math.inf
    with pytest.raises(StudyError, match="compliance calibration needs a load"):
        calibrate(rec, BASE, crank_motion(rec, BASE), params=("compliance",))


def test_motor_current_gives_the_motor_constant(loaded):
    from pressopt.validation import compare_current

    press, rec, truth, m = loaded
    c, cal = compare_current(rec, press, m)
    for k, true in (("motor_constant", 6.0), ("current_zero", 3.0)):
        lo, hi = cal.interval(k, 0.999)
        assert lo < true < hi, (k, cal.x[k], cal.stderr[k])
    assert cal.x["motor_constant"] == pytest.approx(6.0, rel=2e-3)
    assert cal.sigma == pytest.approx(0.2, rel=0.25)  # the sensor noise, plus spline error
    assert c.unit == "A" and c.zero == pytest.approx(3.0, abs=0.02)
    assert c.mean_rms_pct < 0.5  # the model's torque, through K, is the current
    # a wrong motor constant, given: the current is off by T (1/K - 1/K') about its mean
    c2, cal2 = compare_current(rec, press, m, motor_constant=6.6)
    assert cal2.names == ("current_zero",) and cal2.fixed == {"motor_constant": 6.6}
    T = c.model * 6.0  # crank torque on the comparison grid
    miss = T / 6.0 - T / 6.6
    expected = 100 * np.sqrt(np.mean((miss - miss.mean()) ** 2)) / np.max(np.abs(T / 6.6))
    assert c2.mean_rms_pct == pytest.approx(expected, rel=0.1)
    assert c2.mean_rms_pct > 5 * c.mean_rms_pct


def test_current_that_does_not_follow_the_torque_is_refused(loaded):
    from pressopt.validation import compare_current

    press, rec, truth, m = loaded
    flipped = Recording(
        rec.path,
        rec.t,
        displacement=rec.displacement,
        encoder=rec.encoder,
        counts_per_rev=rec.counts_per_rev,
        current=-rec.current,
    )
    with pytest.raises(RecordingError, match="does not rise with the model's crank torque"):
        compare_current(flipped, press, m)


def test_multi_segment_lvm(tmp_path, bench_encoder):
    from pressopt.validation import write_lvm

    rec, truth, _ = bench_encoder
    cols = {"Displacement": (rec.displacement, "mm"), "Acceleration": (rec.acceleration, "g")}
    one = read_recording(write_lvm(tmp_path / "one.lvm", rec.t, cols))
    p = write_lvm(tmp_path / "three.lvm", rec.t, cols, segments=3)
    assert p.read_text().count("***End_of_Header***") == 4  # file header + 3 segments
    three = read_recording(p)
    assert three.meta["lvm_segments"] == "3"
    np.testing.assert_allclose(three.t, one.t)
    np.testing.assert_allclose(three.displacement, one.displacement)
    np.testing.assert_allclose(three.displacement, rec.displacement, rtol=1e-5)
    np.testing.assert_allclose(three.acceleration, one.acceleration)
    n = len(rec.t)
    second = read_recording(p, segment=2)
    parts = np.array_split(np.arange(n), 3)
    np.testing.assert_allclose(second.t, rec.t[parts[1]])
    with pytest.raises(RecordingError, match="segment 4 asked for; the file has 3"):
        read_recording(p, segment=4)


LVM_SEG = """Channels\t1\t
Samples\t4\t
Y_Unit_Label\tmm\t
X_Dimension\tTime\t
X0\t{x0}\t
Delta_X\t0.001\t
***End_of_Header***\t\t
X_Value\t{name}\tComment
"""


def _lvm(segments):
    head = LVM.split("Channels")[0].replace("{xcol}", "No")
    return head + "\n".join(
        LVM_SEG.format(x0=x0, name=name) + "".join(f"\t{v}\n" for v in vals)
        for x0, name, vals in segments
    )


def test_multi_segment_lvm_without_x_values_and_its_errors(tmp_path):
    p = tmp_path / "run.lvm"
    a, b = (1, 2, 3, 4), (5, 6, 7, 8)
    p.write_text(_lvm([(0.0, "Displacement", a), (0.004, "Displacement", b)]))
    rec = read_recording(p)
    np.testing.assert_allclose(rec.t, np.arange(8) * 1e-3)
    np.testing.assert_allclose(rec.displacement, np.arange(1, 9) * 1e-3)
    # two acquisitions a second apart: not one recording
    p.write_text(_lvm([(0.0, "Displacement", a), (1.0, "Displacement", b)]))
    with pytest.raises(
        RecordingError,
        match=r"run.lvm, line \d+: segment 2 starts at 1 s, not "
        r"one step .* after segment 1 ends at 0.003 s",
    ):
        read_recording(p)
    assert read_recording(p, segment=2).t[0] == 1.0
    p.write_text(_lvm([(0.0, "Displacement", a), (0.004, "Position", b)]))
    with pytest.raises(RecordingError, match=r"segment 2 has the channels \['Position'\]"):
        read_recording(p)
    np.testing.assert_allclose(read_recording(p, segment=2).displacement, np.array(b) * 1e-3)


BENCH_STUDY = ROOT / "studies" / "recordings" / "bench_study.toml"


def test_study_validation_key(tmp_path):
    from pressopt.study import load_study, parse_study

    st = load_study(BENCH_STUDY)
    assert st.validation.recording == BENCH_STUDY.parent / "bench.csv"
    assert st.validation.calibrate is True and st.validation.motor_constant is None
    text = BENCH_STUDY.read_text()
    path = BENCH_STUDY  # recordings are found beside the study file
    st = parse_study(text.replace("calibrate = true", 'motor_constant = "6 N*m/A"'), path)
    assert st.validation.motor_constant == 6.0
    for change, words in [
        ("calibrate = true", 'motor_constant = "6 N*m"'),
        ("calibrate = true", 'colour = "red"'),
        ('recording = "bench.csv"', 'recording = "nothing.csv"'),
    ]:
        with pytest.raises(StudyError) as exc:
            parse_study(text.replace(change, words), path)
        msg = str(exc.value)
        assert "validation." in msg or "[validation]" in msg, msg
    assert "N*m/A" in _error(text.replace("calibrate = true", 'motor_constant = "6 N*m"'), path)
    assert "allowed keys" in _error(text.replace("calibrate = true", "colour = 1"), path)
    assert "no such recording" in _error(text.replace('"bench.csv"', '"x.csv"'), path)
    knuckle = (
        ROOT / "studies" / "knuckle.toml"
    ).read_text() + '\n[validation]\nrecording = "recordings/bench.csv"\n'
    assert "crank_slider drive only" in _error(knuckle, ROOT / "studies" / "knuckle.toml")


def _error(text, path):
    from pressopt.study import parse_study

    with pytest.raises(StudyError) as exc:
        parse_study(text, path)
    return str(exc.value)


@pytest.fixture(scope="module")
def bench_validation():
    from pressopt.study import load_study
    from pressopt.validation import study_validation

    study = load_study(BENCH_STUDY)
    return study, study_validation(study)


def test_bench_study_recovers_the_bench(bench_validation):
    """bench.csv (make_bench.py): stiffness 200 kN/mm, K = 6 N m/A, i0 = 3 A, gain 1.01."""
    _, res = bench_validation
    cal = res["calibration"]
    for k, true in (
        ("gain", 1.01),
        ("zero", 2.5e-3),
        ("phase", math.radians(-20.0)),
        ("e", 0.006),
        ("l", 0.2),
        ("compliance", 5e-9),
        ("motor_constant", 6.0),
        ("current_zero", 3.0),
    ):
        lo, hi = cal[k]["ci95"]
        assert lo < true < hi, (k, cal[k])
    lo, hi = cal["stiffness"]["ci95"]
    assert lo < 2e8 < hi
    assert set(res["comparison"]) == {"displacement", "acceleration", "current"}
    assert abs(res["spectrum"]["residual_peak_hz"] - 180.0) < 6.0


def test_validate_command_takes_the_study_recording(tmp_path, capsys):
    from pressopt.app.cli import main

    assert main(["validate", str(BENCH_STUDY), "-o", str(tmp_path), "--no-report"]) == 0
    out = capsys.readouterr().out
    assert "bench.csv" in out and "calibration: compliance = " in out
    assert "calibration: motor_constant = " in out and "current: RMS" in out
    import json

    res = json.loads((tmp_path / "validation.json").read_text())  # strict JSON
    assert res["calibration"]["stiffness"]["unit"] == "N/m"
    assert res["calibration"]["compliance"]["study"] == 0.0  # the study's drive is rigid
    assert (
        main(
            [
                "validate",
                str(BENCH_STUDY),
                "--motor-constant",
                "6",
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    assert "motor_constant = 6 N·m/A (given)" in capsys.readouterr().out
    assert main(["validate", str(ROOT / "studies" / "paper.toml")]) == 2
    assert "no recording" in capsys.readouterr().err
    lvm = ROOT / "studies" / "recordings" / "bench.lvm"  # two segments of 960 samples
    assert (
        main(
            [
                "validate",
                str(BENCH_STUDY),
                str(lvm),
                "--segment",
                "2",
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    assert "bench.lvm: 960 samples" in capsys.readouterr().out


@pytest.fixture(scope="module")
def report_page(bench_validation, tmp_path_factory):
    from pressopt.report import ReportContext, write_report

    study, res = bench_validation
    prob = study.problem()
    ctx = ReportContext(
        study_name=study.name,
        study_hash=study.hash,
        version="0.1.0",
        problem=prob,
        baseline_x=study.start(),
        study_text=study.text,
        validation=res,
    )
    path = write_report(tmp_path_factory.mktemp("report"), ctx)
    return path, path.read_text(encoding="utf-8")


def test_report_validation_section(report_page):
    _, text = report_page
    assert '<section id="validation">' in text and 'href="#validation"' in text
    sec = text[text.index('<section id="validation">') : text.index('<section id="provenance">')]
    for words in (
        "Calibrated parameters",
        "stiffness of frame and drive k",
        "kN/mm",
        "crank torque per motor current K",
        "N·m/A",
        "µm/kN",
        "95 % interval",
        "179.2 Hz",
        "deviations below 5 %",
    ):
        assert words in sec, words
    ids = {
        "fig-validation-" + k
        for k in (
            "displacement",
            "acceleration",
            "current",
            "speed",
            "harmonics",
            "spectrum",
            "calibration",
        )
    }
    specs = {fid: (data, layout) for fid, data, layout in plotly_specs(text)}
    assert ids <= set(specs)
    unit = re.compile(r"\[[^\]]+\]")
    for fid in ids:  # every axis a trace uses has a unit
        data, layout = specs[fid]
        for t in data:
            for ax in ("xaxis" + t.get("xaxis", "x")[1:], "yaxis" + t.get("yaxis", "y")[1:]):
                title = layout.get(ax, {}).get("title", {}).get("text") or ""
                assert unit.search(title), (fid, ax, title)


def test_report_validation_error_is_shown(bench_validation, tmp_path):
    from pressopt.report import ReportContext, render

    study, _ = bench_validation
    text = render(
        ReportContext(
            study_name="x",
            study_hash="0" * 64,
            version="0",
            problem=study.problem(),
            baseline_x=study.start(),
            validation={"error": "bench.csv, line 9: <gap>"},
        )
    )
    assert "could not be used: bench.csv, line 9: &lt;gap&gt;" in text


@pytest.mark.slow
@needs_chromium
def test_report_validation_in_headless_chromium(report_page):
    path, text = report_page
    n = int(re.search(r'data-figures="(\d+)"', text).group(1))
    url = path.resolve().as_uri()
    dt = DevTools(chromium())
    try:
        open_report(dt, url, n)
        traces = dt.js(
            "document.querySelectorAll('#fig-validation-current .scatterlayer .trace').length"
        )
        assert traces == 3 + 3  # 3 cycles, mean, model; the residual
        dt.send("Runtime.evaluate", {"expression": "1"})
    finally:
        dt.close()
    errors = console_errors(dt.events)
    assert not errors, errors
    fetched = [
        e["params"]["request"]["url"]
        for e in dt.events
        if e.get("method") == "Network.requestWillBeSent"
        and e["params"]["request"]["url"] not in (url,)
        and not e["params"]["request"]["url"].startswith("data:")
    ]
    assert not fetched, fetched


# ----- lost samples in a recording without a time column --------------------------------------
W60 = 2 * math.pi  # 60 rpm: the slow bench run of the reliability report
LOST = slice(5000, 5100)  # a buffer overflow: 100 samples of a 6-revolution, 2 kHz run


@pytest.fixture(scope="module")
def slow_run():
    """6 revolutions of the baseline at 60 rpm, 2 kHz, a 4096-count encoder; the samples
    with 100 of them lost after sample index 4999."""
    press = Press(r=0.050, l=0.200, e=0.006, omega=W60)
    rec, truth = synthetic_recording(
        press,
        duration=6.0,
        fs=FS,
        fluctuation=0.04,
        noise_s=2e-5,
        noise_a=0.02,
        counts_per_rev=4096,
        seed=21,
    )
    keep = np.ones(len(rec.t), bool)
    keep[LOST] = False
    return press, rec, truth, keep


def _untimed_csv(path, rec, keep, encoder=True):
    """A CSV without a time column: the sampling rate in the header, as a data logger writes
    it; only the samples in ``keep``."""
    cols = {
        "displacement": (rec.displacement[keep], "mm"),
        "acceleration": (rec.acceleration[keep], "m/s^2"),
    }
    if encoder:
        cols["encoder"] = (rec.encoder[keep], "count")
    meta = {"counts_per_rev": 4096} if encoder else {}
    write_csv(path, rec.t[keep], cols, meta={**meta, "sample_rate": 2000}, digits=9)
    lines = path.read_text().splitlines()
    path.write_text(
        "\n".join(ln if ln.startswith("#") else ln.split(",", 1)[1] for ln in lines) + "\n"
    )
    return path


def _untimed_lvm(path, rec, keep):
    """A LabVIEW file written with ``X_Columns = No``: the time is X0 + k Delta_X."""
    from pressopt.validation import write_lvm

    write_lvm(
        path,
        rec.t[keep],
        {"Displacement": (rec.displacement[keep], "mm"), "Encoder": (rec.encoder[keep], "count")},
    )
    out, data = [], False
    for ln in path.read_text().splitlines():
        if ln.startswith("X_Columns"):
            ln = "X_Columns\tNo"
        elif ln.startswith("Operator"):
            out.append(ln)
            ln = "counts_per_rev\t4096"
        elif data and ln.strip():
            ln = "\t" + ln.split("\t", 1)[1]
        data = data or ln.startswith("X_Value")
        out.append(ln)
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.parametrize("kind", ["csv", "lvm"])
def test_lost_samples_without_a_time_column_are_refused(tmp_path, slow_run, kind):
    """Without a time column the time is k / fs, so 100 lost samples would stretch the
    cycles after them unseen (60.50 rpm, a speed fluctuation of 1.07 in that cycle): the
    encoder's jump of 207 counts in one sample, against 2.05, gives them away."""
    _, rec, _, keep = slow_run
    write = _untimed_csv if kind == "csv" else _untimed_lvm
    intact = read_recording(write(tmp_path / f"ok.{kind}", rec, np.ones(len(rec.t), bool)))
    assert len(intact) == len(rec.t) and intact.gaps == []
    path = write(tmp_path / f"lost.{kind}", rec, keep)
    first = 4 if kind == "csv" else intact_first_line(path)
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    msg = str(exc.value)
    assert f"lost.{kind}, line {first + 5000}: " in msg, msg
    assert "sample index 4999 to 5000" in msg and "no time column" in msg, msg
    jump = rec.encoder[5100] - rec.encoder[4999]
    assert f"advances {jump:.0f} counts" in msg and "about 100 samples" in msg, msg
    assert "--retime-gaps" in msg and "\n" not in msg and "np.float64" not in msg


def intact_first_line(path):
    """The line of the first data row of a one-segment .lvm file."""
    lines = path.read_text().splitlines()
    return next(k for k, ln in enumerate(lines) if ln.startswith("X_Value")) + 2


def test_lost_samples_re_timed_from_the_encoder(tmp_path, slow_run):
    """With ``retime_gaps`` the samples after the jump are moved by the samples lost (from
    the encoder's count), and the crank motion is that of the intact recording."""
    press, rec, truth, keep = slow_run
    back = read_recording(_untimed_csv(tmp_path / "lost.csv", rec, keep), retime_gaps=True)
    assert back.gaps == [(5000, 100, 5004)]
    np.testing.assert_allclose(back.t, rec.t[keep], atol=1.5 / FS)
    m = crank_motion(back, press)
    assert m.mean_speed * 30 / math.pi == pytest.approx(60.0, abs=0.02)
    assert np.max(m.speed_fluctuation()) == pytest.approx(0.04, abs=0.01)


def test_lost_samples_without_an_encoder_show_in_the_displacement(tmp_path, slow_run):
    """No encoder: the displacement steps 100 samples' worth at once; a single bad sample (a
    spike) is no gap."""
    _, rec, _, keep = slow_run
    path = _untimed_csv(tmp_path / "lost.csv", rec, keep, encoder=False)
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    msg = str(exc.value)
    assert "lost.csv, line 5003: the displacement jumps" in msg, msg  # one header line less
    assert "sample index 4999 to 5000" in msg and " mm " in msg, msg
    with pytest.raises(RecordingError, match="needs an encoder"):
        read_recording(path, retime_gaps=True)
    spiky = rec.displacement.copy()
    spiky[3000] += 2e-3
    rec2 = Recording(rec.path, rec.t, displacement=spiky, acceleration=rec.acceleration)
    read_recording(
        _untimed_csv(tmp_path / "spike.csv", rec2, np.ones(len(rec.t), bool), encoder=False)
    )


def _slow_study(tmp_path, extra=""):
    text = (
        (ROOT / "studies" / "paper.toml")
        .read_text()
        .replace('speed = "250 rpm"', 'speed = "60 rpm"')
        .replace('bounds = ["237.5 rpm", "262.5 rpm"]', 'bounds = ["50 rpm", "70 rpm"]')
    )
    path = tmp_path / "slow.toml"
    path.write_text(text + extra)
    return path


def test_validate_command_refuses_lost_samples_or_re_times_them(tmp_path, slow_run, capsys):
    from pressopt.app.cli import main

    _, rec, _, keep = slow_run
    study = _slow_study(tmp_path)
    lost = _untimed_csv(tmp_path / "lost.csv", rec, keep)
    assert (
        main(["validate", str(study), str(lost), "--calibrate", "-o", str(tmp_path), "--no-report"])
        == 2
    )
    err = capsys.readouterr().err
    assert "lost.csv, line 5004: the encoder advances" in err and "Traceback" not in err
    assert (
        main(
            [
                "validate",
                str(study),
                str(lost),
                "--calibrate",
                "--retime-gaps",
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "mean speed 60.00 rpm" in out, out
    assert "100 samples lost before sample index 5000 (line 5004)" in out, out
    import json

    res = json.loads((tmp_path / "validation.json").read_text())
    assert res["recording"]["gaps"] == [{"sample": 5000, "line": 5004, "lost": 100}]
    assert max(res["motion"]["speed_fluctuation"]) < 0.06
    assert res["comparison"]["acceleration"]["mean_rms_pct"] < 2.0
    # the study's [validation] table opts in for `pressopt run` and `pressopt report` too
    study = _slow_study(tmp_path, '\n[validation]\nrecording = "lost.csv"\nretime_gaps = true\n')
    assert main(["validate", str(study), "-o", str(tmp_path), "--no-report"]) == 0
    assert "100 samples lost before sample index 5000" in capsys.readouterr().out


# ----- the residual spectrum of a displacement-only recording ----------------------------------
def test_residual_spectrum_from_the_displacement_without_an_accelerometer(tmp_path, capsys):
    """The source study's bench had a potentiometer: a 37 Hz, 20 µm vibration of the slide
    shows in the displacement's residual spectrum, which the command computes when there is
    no acceleration channel, and says so; the report labels it in mm."""
    import json

    from pressopt.app.cli import main
    from pressopt.report import ReportContext, render
    from pressopt.study import load_study

    study = load_study(ROOT / "studies" / "paper.toml")
    rec, _ = synthetic_recording(
        study.press(), duration=12 * 0.24, fs=FS, noise_s=5e-6, gain_s=1.01, zero_s=2e-3, seed=3
    )
    d = rec.displacement + 20e-6 * np.sin(2 * np.pi * 37.0 * rec.t)
    path = write_csv(tmp_path / "pot.csv", rec.t, {"displacement": (d, "mm")}, digits=9)
    assert (
        main(["validate", str(ROOT / "studies" / "paper.toml"), str(path), "-o", str(tmp_path)])
        == 0
    )
    out = capsys.readouterr().out
    assert "spectrum of the displacement" in out and "m/s^2" not in out.split("spectrum")[1]
    res = json.loads((tmp_path / "validation.json").read_text())
    sp = res["spectrum"]
    assert sp["channel"] == "displacement" and sp["unit"] == "m"
    assert abs(sp["residual_peak_hz"] - 37.0) < 1.0
    assert any("no acceleration channel" in n for n in res["notes"])
    page = (tmp_path / "validation.html").read_text(encoding="utf-8")
    assert "Displacement spectrum" in page and "PSD [mm^2" in page  # plotly writes / as \\u002f
    assert "Acceleration spectrum" not in page
    from pressopt.validation import study_validation

    full = study_validation(study, path)
    text = render(
        ReportContext(
            study_name="x",
            study_hash="0" * 64,
            version="0",
            problem=study.problem(),
            baseline_x=study.start(),
            validation=full,
        )
    )
    sec = text[text.index('<section id="validation">') :]
    assert "measured [mm]" in sec and "m/s²" not in sec.split("Harmonics")[1].split("</p>")[0]
    assert "<li>the harmonics and the residual spectrum are of the displacement" in sec


# ----- what the command says: a calibration not done, the recording, hints, numbers -----------
def test_lvm_encoder_without_counts_per_rev_hints_the_option(tmp_path, bench_encoder, capsys):
    from pressopt.app.cli import main
    from pressopt.validation import write_lvm

    rec, _, _ = bench_encoder
    p = write_lvm(
        tmp_path / "enc.lvm",
        rec.t,
        {"Displacement": (rec.displacement, "mm"), "Encoder": (rec.encoder, "count")},
    )
    with pytest.raises(RecordingError) as exc:
        read_recording(p)
    msg = str(exc.value)
    assert "--counts-per-rev" in msg and "# counts_per_rev" not in msg, msg
    assert read_recording(p, counts_per_rev=4096).counts_per_rev == 4096
    assert (
        main(
            [
                "validate",
                str(ROOT / "studies" / "paper.toml"),
                str(p),
                "--counts-per-rev",
                "4096",
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    assert "crank motion from the encoder" in capsys.readouterr().out
    csv = tmp_path / "enc.csv"
    csv.write_text("time [s], encoder [count]\n0,1\n0.1,2\n0.2,3\n0.3,4\n")
    with pytest.raises(RecordingError, match=r"'# counts_per_rev = 2048'.*--counts-per-rev"):
        read_recording(csv)


def test_calibrate_without_an_encoder_says_why(tmp_path, capsys):
    """bench.lvm has no encoder: --calibrate cannot fit the displacement (its crank angle
    would come from the displacement itself), and the summary and JSON say so."""
    import json

    from pressopt.app.cli import main

    lvm = ROOT / "studies" / "recordings" / "bench.lvm"
    assert (
        main(
            [
                "validate",
                str(ROOT / "studies" / "paper.toml"),
                str(lvm),
                "--calibrate",
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "note: calibration: the displacement calibration" in out, out
    assert "no encoder or crank-angle channel" in out, out
    res = json.loads((tmp_path / "validation.json").read_text())
    assert any("not done" in n for n in res["notes"])
    assert "e" not in res.get("calibration", {})
    # without --calibrate nothing was asked and nothing is said
    assert (
        main(
            [
                "validate",
                str(ROOT / "studies" / "paper.toml"),
                str(lvm),
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    assert "not done" not in capsys.readouterr().out


def test_command_line_recording_stands_in_for_the_study_one(tmp_path, capsys):
    """A [validation] table with the sensor's settings and no recording: the study loads,
    `pressopt validate STUDY RECORDING` uses the recording given, without one it says what
    is missing, and the report commands warn that there is no validation section."""
    from pressopt.app.cli import main
    from pressopt.app.console import Out
    from pressopt.app.runner import validation_first
    from pressopt.study import load_study

    study = tmp_path / "s.toml"
    study.write_text(
        (ROOT / "studies" / "paper.toml").read_text()
        + "\n[validation]\ncounts_per_rev = 2048\ncalibrate = false\n"
    )
    assert load_study(study).validation.recording is None
    assert main(["check", str(study)]) == 0
    capsys.readouterr()
    assert (
        main(
            [
                "validate",
                str(study),
                str(ROOT / "studies" / "recordings" / "bench.csv"),
                "-o",
                str(tmp_path),
                "--no-report",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "crank motion from the encoder" in out and "calibration: e = " not in out
    assert main(["validate", str(study)]) == 2
    err = capsys.readouterr().err
    assert "no recording" in err and "[validation] recording" in err, err
    assert validation_first(load_study(study), Out(False)) == (None, None)
    assert "names no recording: the report has no validation section" in capsys.readouterr().err


def test_messages_print_plain_numbers(tmp_path):
    """Numbers in messages read as numbers with their unit, never np.float64(...) or
    array(...)."""
    from pressopt.errors import ModelError

    p = tmp_path / "t.csv"
    p.write_text(HEAD + "0,1,2\n0.001,1,2\n0.0005,1,2\n0.002,1,2\n")
    with pytest.raises(RecordingError, match=r"time is not increasing: 0\.0005 s after 0\.001 s$"):
        read_recording(p)
    p.write_text(HEAD + "0,1,2\n0.001,1,2\n0.002,1,2\n0.004,1,2\n0.005,1,2\n")
    with pytest.raises(RecordingError, match=r"after 0\.002 s, more than"):
        read_recording(p)
    msgs = []
    for kw in (
        dict(r=-0.05),
        dict(omega=-1.0),
        dict(omega=np.float64(-3.0)),
        dict(l=np.nan),
        dict(r=np.array([0.05, -0.05])),
    ):
        args = dict(r=0.05, l=0.2, e=0.0, omega=1.0) | kw
        with pytest.raises(ModelError) as exc:
            Press(**args)
        msgs.append(str(exc.value))
    from pressopt.model.dynamics import Friction, Masses

    for make in (lambda: Masses(crank=-1.0), lambda: Friction(guide=np.float64(2.0))):
        with pytest.raises(ModelError) as exc:
            make()
        msgs.append(str(exc.value))
    for m in msgs:
        assert "np.float64" not in m and "array(" not in m, m
    assert "got r = -0.05 m" in msgs[0] and "got -1 rad/s" in msgs[1], msgs
    assert "got -1 kg" in msgs[5] and "got 2" in msgs[6], msgs


@pytest.mark.parametrize("cpr", [None, 4096])
def test_too_few_samples_a_revolution_is_one_clear_error(cpr):
    """At 60 Hz and 250 rpm (14.4 samples a revolution) the crank-motion spline had more
    coefficients than samples and scipy's ValueError escaped; now the recording is refused
    with the samples a revolution and what to do."""
    from pressopt.validation import RecordingError

    rec, _ = synthetic_recording(BASE, duration=12 * 0.24, fs=60.0, counts_per_rev=cpr, seed=1)
    with pytest.raises(RecordingError, match=r"14\.\d samples a revolution are too few"):
        crank_motion(rec, BASE)
    with pytest.raises(RecordingError, match=r"knots_per_rev <= 3"):
        crank_motion(rec, BASE, knots_per_rev=8)
    rec, _ = synthetic_recording(BASE, duration=12 * 0.24, fs=100.0, counts_per_rev=cpr, seed=1)
    assert crank_motion(rec, BASE).knots_per_rev == 4  # 24 a revolution: only 4 knots fit
