"""Write ``bench.csv`` and ``bench.lvm``: a small synthetic recording of the study's baseline.

The baseline of ``studies/paper.toml`` (r 50 mm, l 200 mm, e 6 mm, 250 rpm) runs four
revolutions, sampled at 2 kHz as on the study's bench (an NI USB-6009 board): a linear
potentiometer on the slide (gain 1.01, zero 2.5 mm, noise 0.05 mm), a piezoelectric
accelerometer (gain 0.98, noise 0.3 m/s^2) that also picks up a damped 180 Hz mode of the
frame struck at each BDC, and a 2048-count encoder on the crank whose index lies 20 deg
after TDC. The crank speed fluctuates by 4 % a revolution. Run from anywhere:

    python studies/recordings/make_bench.py
"""

from __future__ import annotations

import math
from pathlib import Path

from pressopt.press import Press
from pressopt.validation import synthetic_recording, write_csv, write_lvm

HERE = Path(__file__).resolve().parent
CPR = 2048


def main() -> Path:
    press = Press(r=0.050, l=0.200, e=0.006, omega=250 * math.pi / 30)
    rec, truth = synthetic_recording(
        press, duration=4 * 0.24, fs=2000.0, fluctuation=0.04, theta0=0.5, noise_s=5e-5,
        noise_a=0.3, gain_s=1.01, zero_s=2.5e-3, gain_a=0.98, zero_a=0.0,
        resonance=(180.0, 0.02, 5.0), counts_per_rev=CPR, encoder_offset=math.radians(-20.0),
        seed=7)
    # the LabVIEW file holds the two analogue channels (the encoder went to a counter input)
    write_lvm(HERE / "bench.lvm", rec.t, {"Displacement": (rec.displacement, "mm"),
                                          "Acceleration": (rec.acceleration, "m/s^2")},
              operator="bench")
    return write_csv(
        HERE / "bench.csv", rec.t,
        {"displacement": (rec.displacement, "mm"), "acceleration": (rec.acceleration, "m/s^2"),
         "encoder": (rec.encoder, "count")},
        meta={"counts_per_rev": CPR, "source": "synthetic, studies/recordings/make_bench.py",
              "drive": "r 50 mm, l 200 mm, e 6 mm, 250 rpm, fluctuation 4 %",
              "sensors": "potentiometer gain 1.01 zero 2.5 mm; accelerometer gain 0.98; "
                         "180 Hz mode zeta 0.02 5 m/s^2 at BDC; encoder index 20 deg after TDC"})


if __name__ == "__main__":
    print(main())
