"""Write ``bench.csv`` and ``bench.lvm``: a small synthetic recording of the study's baseline.

The baseline of ``studies/paper.toml`` (r 50 mm, l 200 mm, e 6 mm, 250 rpm, its masses,
friction and three stations' loads) runs four revolutions, sampled at 2 kHz as on the study's
bench (an NI USB-6009 board): a linear potentiometer on the slide (gain 1.01, zero 2.5 mm,
noise 0.02 mm), a piezoelectric accelerometer (gain 0.98, noise 0.3 m/s^2) that also picks up
a damped 180 Hz mode of the frame struck at each BDC, and a 2048-count encoder on the crank
whose index lies 20 deg after TDC. The crank speed fluctuates by 4 % a revolution. Frame and
drive have a stiffness of 200 kN/mm (compliance 5 um/kN): the slide stops up to 0.036 mm
short under the piercing load. The motor current is the crank torque over K = 6 N m/A
(motor torque constant times the belt and gear ratio) plus a no-load current of 3 A, with
0.2 A of noise. ``bench.lvm`` holds the analogue channels in two LabVIEW segments; the
CSV also the encoder. Run from anywhere:

    python studies/recordings/make_bench.py
"""

from __future__ import annotations

import math
from pathlib import Path

from pressopt.study import load_study
from pressopt.validation import synthetic_recording, write_csv, write_lvm

HERE = Path(__file__).resolve().parent
CPR = 2048
STIFFNESS = 2e8  # N/m
MOTOR_CONSTANT, CURRENT_ZERO = 6.0, 3.0  # N m/A, A


def main() -> Path:
    press = load_study(HERE.parent / "paper.toml").press()
    rec, truth = synthetic_recording(
        press,
        duration=4 * 0.24,
        fs=2000.0,
        fluctuation=0.04,
        theta0=0.5,
        noise_s=2e-5,
        noise_a=0.3,
        gain_s=1.01,
        zero_s=2.5e-3,
        gain_a=0.98,
        zero_a=0.0,
        resonance=(180.0, 0.02, 5.0),
        counts_per_rev=CPR,
        encoder_offset=math.radians(-20.0),
        stiffness=STIFFNESS,
        motor_constant=MOTOR_CONSTANT,
        current_zero=CURRENT_ZERO,
        noise_current=0.2,
        seed=7,
    )
    # the LabVIEW file holds the two analogue channels (the encoder went to a counter input)
    write_lvm(
        HERE / "bench.lvm",
        rec.t,
        {
            "Displacement": (rec.displacement, "mm"),
            "Acceleration": (rec.acceleration, "m/s^2"),
            "Motor current": (rec.current, "A"),
        },
        operator="bench",
        segments=2,
    )
    return write_csv(
        HERE / "bench.csv",
        rec.t,
        {
            "displacement": (rec.displacement, "mm"),
            "acceleration": (rec.acceleration, "m/s^2"),
            "encoder": (rec.encoder, "count"),
            "motor current": (rec.current, "A"),
        },
        meta={
            "counts_per_rev": CPR,
            "source": "synthetic, studies/recordings/make_bench.py",
            "drive": "studies/paper.toml baseline, fluctuation 4 %, stiffness 200 kN/mm",
            "sensors": "potentiometer gain 1.01 zero 2.5 mm; accelerometer gain 0.98; "
            "180 Hz mode zeta 0.02 5 m/s^2 at BDC; encoder index 20 deg after TDC; "
            "motor current = crank torque / 6 N*m/A + 3 A",
        },
    )


if __name__ == "__main__":
    print(main())
