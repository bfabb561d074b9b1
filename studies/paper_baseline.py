"""Evaluate the source study's baseline drive and print its figures with units.

    python studies/paper_baseline.py

The paper (shared/seed) gives the geometry and speed (r = 50 mm, l = 200 mm,
e = 6 mm, 250 rpm) but no masses, friction or process loads; this study's
assumptions for a small three-station progressive press are stated in
``studies/paper.toml`` (read here), so that every figure can be traced. The paper's
own figures are printed beside the computed ones and are not asserted: MODEL.md explains why most of
them cannot be reproduced (its Tables 1 and 2 do not follow from its designs).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pressopt.model.metrics import (
    acceleration_irregularity,
    peak_acceleration,
    velocity_nonuniformity,
    working_window_grid,
)
from pressopt.study import load_study

RPM = np.pi / 30

# --- the assumptions of this study (the paper gives none): studies/paper.toml, the one place
# they are written (masses, friction, the three stations' process loads)
STUDY = load_study(Path(__file__).with_name("paper.toml"))
BASELINE = STUDY.press()
MASSES, FRICTION, STATIONS = BASELINE.masses, BASELINE.friction, list(BASELINE.stations)

PAPER = {  # Table 2 of the source study, "initial model"
    "stroke": "96 mm (section 3)",
    "peak acceleration": "15.6 m/s^2 (= r n (1 + r/l) with n in rpm: a units slip)",
    "K_v": "0.48",
    "max reaction force": "4.8 kN",
    "energy per cycle": "230 J",
    "mechanical efficiency": "0.86",
}


def main() -> None:
    press = BASELINE
    cs = press.geometry
    theta = np.linspace(0.0, 2 * np.pi, 3601)[:-1]
    kin = press.kinematics(theta)
    window = press.kinematics(working_window_grid())
    resp = press.response(theta)
    energy = press.energy()
    rows = [
        ("stroke", f"{cs.stroke * 1e3:.2f} mm", PAPER["stroke"]),
        ("down-stroke angle", f"{np.degrees(cs.theta_bdc):.2f} deg", "-"),
        ("time ratio (down/up)", f"{cs.time_ratio:.4f}", "-"),
        ("max pressure angle", f"{np.degrees(cs.max_pressure_angle):.2f} deg", "-"),
        (
            "peak acceleration max|a|",
            f"{peak_acceleration(kin.a):.2f} m/s^2",
            PAPER["peak acceleration"],
        ),
        ("K_a over the cycle", f"{acceleration_irregularity(kin.a):.3f}", "0.62"),
        ("K_v, working window 60-120 deg", f"{velocity_nonuniformity(window.v):.3f}", PAPER["K_v"]),
        ("K_v over the whole cycle", f"{velocity_nonuniformity(kin.v):.3f}", "-"),
        ("peak crank torque", f"{np.max(resp.torque):.1f} N m", "-"),
        (
            "peak main-bearing force",
            f"{np.max(resp.main_bearing_load) / 1e3:.2f} kN",
            PAPER["max reaction force"],
        ),
        ("input energy per cycle", f"{energy.input_work:.2f} J", PAPER["energy per cycle"]),
        ("  process work", f"{energy.process_work:.2f} J", "-"),
        ("  friction work", f"{energy.friction_work:.2f} J", "-"),
        ("motor work without regeneration", f"{energy.motor_work:.2f} J", "-"),
        ("flywheel energy demand", f"{energy.flywheel_energy:.2f} J", "-"),
        ("mechanical efficiency", f"{energy.efficiency:.3f}", PAPER["mechanical efficiency"]),
    ]
    print("pressopt: source study baseline, r 50 mm, l 200 mm, e 6 mm, 250 rpm, 3 stations")
    print(f"{'quantity':34s} {'computed':>16s}   paper")
    for name, value, paper in rows:
        print(f"{name:34s} {value:>16s}   {paper}")


if __name__ == "__main__":
    main()
