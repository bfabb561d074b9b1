"""Synthetic recordings from the model, with known sensors, speed fluctuation, a structural
mode, a stiffness and a motor current: the tests' and the example bench's data."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._typing import Array
from ..units import TWO_PI
from .compare import slide_load_at
from .motion import slide_derivatives
from .recording import Recording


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
    s, s1, s2 = slide_derivatives(press.geometry, theta, 2)
    a = s2 * omega**2 + s1 * tdd
    rigid_s, rigid_a = s, a
    if stiffness is not None:
        s = s - slide_load_at(press, theta, omega, tdd) / stiffness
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
