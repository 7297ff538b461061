"""The ``phone`` profile's sensors: a 1 Hz receiver with its own smoothing filter, a MEMS gyro.

A phone-grade receiver (a phone's chipset, a telematics logger's module) gives one fix a
second. Its error is metres and wanders slowly (atmosphere, multipath from the same buildings,
the satellites moving): a second-order Gauss–Markov process per axis, which is smooth from one
second to the next, as a receiver that weighs its Doppler makes it, and bounded over minutes.
The receiver does not report its raw solution either: a constant-velocity tracking filter
(an alpha–beta filter, critically damped) smooths it. That filter follows a steady speed
without lag, but lags an acceleration: pulling away, its speed trails the car's; in a turn,
its track cuts the corner. Speed and course are the filter's, so they lag with it.

The yaw rate comes from a MEMS gyro (a phone on the dashboard, the logger's own chip): a bias
of tenths of a degree per second up to 2 deg/s that drifts, 1–3 % scale error and tenths of
a deg/s of white noise, an order of magnitude worse than a vehicle's ESC yaw sensor.

Every value is drawn once per session (docs/synthetic-drives.md lists the ranges). Pure:
generators in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpsguard_tools import sensors
from gpsguard_tools.drive import F64

PHONE_RATE_HZ = 1
HORIZONTAL_SIGMA_M = (3.0, 10.0)
"""The wandering error's horizontal RMS, √(σ_east² + σ_north²); each axis gets σ/√2."""
MARKOV_TAU_S = (20.0, 90.0)
WHITE_SIGMA_M = (0.2, 0.6)
"""The raw solution's fix-to-fix noise per axis, before the receiver's filter."""
FILTER_ALPHA = (0.3, 0.5)
"""The position gain of the receiver's alpha–beta filter (1 = no smoothing)."""
RANGE_ERROR_M = 5.0
"""The user-equivalent range error that turns the horizontal σ into the HDOP the receiver
reports (HDOP = σ / range error): 0.6–2.0 for 3–10 m, what phones show in the open."""
SATELLITES = (6, 14)
MEMS_BIAS_DPS = (0.2, 2.0)
MEMS_DRIFT_SIGMA_DPS = (0.05, 0.3)
MEMS_DRIFT_TAU_S = (60.0, 300.0)
MEMS_NOISE_SIGMA_DPS = (0.1, 0.5)
MEMS_SCALE_ERROR = (0.01, 0.03)
MEMS_DECIMALS = 2
BURN_IN_TAUS = 5.0
"""The wandering error starts this many time constants before the first fix (stationary)."""


@dataclass(frozen=True)
class PhoneGpsErrors:
    """A phone receiver's error draws (m per axis unless named otherwise)."""

    profile: str
    rate_hz: int
    white_sigma_m: float
    markov_sigma_m: float
    """σ per axis of the second-order Gauss–Markov error."""
    markov_tau_s: float
    """Its time constant: each of its two first-order stages has τ/2."""
    horizontal_sigma_m: float
    filter_alpha: float
    filter_beta: float
    hdop: float
    satellites: int


def draw_phone_gps_errors(rng: np.random.Generator) -> PhoneGpsErrors:
    """Per-session errors of a phone receiver; beta makes the filter critically damped."""
    horizontal = float(rng.uniform(*HORIZONTAL_SIGMA_M))
    tau = float(rng.uniform(*MARKOV_TAU_S))
    white = float(rng.uniform(*WHITE_SIGMA_M))
    alpha = float(rng.uniform(*FILTER_ALPHA))
    satellites = int(rng.integers(SATELLITES[0], SATELLITES[1] + 1))
    return PhoneGpsErrors("phone", PHONE_RATE_HZ, white, horizontal / math.sqrt(2.0), tau,
                          horizontal, alpha, critical_beta(alpha),
                          round(horizontal / RANGE_ERROR_M, 1), satellites)


def critical_beta(alpha: float) -> float:
    """The velocity gain that makes an alpha–beta filter critically damped (Kalata)."""
    return 2.0 * (2.0 - alpha) - 4.0 * math.sqrt(1.0 - alpha)


def draw_mems_yaw_errors(rng: np.random.Generator) -> sensors.YawRateErrors:
    """Per-session MEMS gyro errors; the same draws in the same order as the CAN yaw sensor's
    (``sensors.draw_yaw_rate_errors``), so the speedometer of a seed stays that of the others."""
    return sensors.YawRateErrors(
        bias_dps=float(rng.uniform(*MEMS_BIAS_DPS)) * float(rng.choice((-1.0, 1.0))),
        drift_sigma_dps=float(rng.uniform(*MEMS_DRIFT_SIGMA_DPS)),
        drift_tau_s=float(rng.uniform(*MEMS_DRIFT_TAU_S)),
        noise_sigma_dps=float(rng.uniform(*MEMS_NOISE_SIGMA_DPS)),
        scale_error=float(rng.uniform(*MEMS_SCALE_ERROR)) * float(rng.choice((-1.0, 1.0))),
        quantum_dps=10.0**-MEMS_DECIMALS,
    )


def second_order_markov(rng: np.random.Generator, n: int, dt_s: float, sigma: float,
                        tau_s: float) -> F64:
    """n stationary samples of two cascaded first-order Gauss–Markov stages of τ/2 each, σ.

    The first stage is ``sensors.gauss_markov``; the second low-passes it with the same pole
    phi, which divides its variance by (1 + phi)² / (1 + phi²): the first stage's σ is raised by
    that factor so the output's is ``sigma``. Unlike a first-order process, its rate of change
    has a finite spread (about σ / (τ/2) per second): the error is smooth between fixes.
    """
    stage_tau_s = tau_s / 2.0
    phi = math.exp(-dt_s / stage_tau_s)
    burn = int(math.ceil(BURN_IN_TAUS * tau_s / dt_s))
    first = sensors.gauss_markov(rng, n + burn, dt_s,
                                 sigma * (1.0 + phi) / math.sqrt(1.0 + phi * phi), stage_tau_s)
    out = np.empty_like(first)
    previous = float(first[0])
    for k, value in enumerate(first):
        previous = phi * previous + (1.0 - phi) * float(value)
        out[k] = previous
    return out[burn:]


def alpha_beta(measured_m: F64, dt_s: float, alpha: float, beta: float) -> tuple[F64, F64]:
    """Positions and velocities (m, m/s) of an alpha–beta filter over one axis of fixes.

    It starts at the first fix, at rest (every drive starts parked).
    """
    position = np.empty_like(measured_m)
    velocity = np.empty_like(measured_m)
    x, v = float(measured_m[0]), 0.0
    for k, z in enumerate(measured_m):
        if k > 0:
            x += v * dt_s
            residual = float(z) - x
            x += alpha * residual
            v += beta * residual / dt_s
        position[k], velocity[k] = x, v
    return position, velocity


def phone_error_m(rng: np.random.Generator, true_east_m: F64, true_north_m: F64,
                  errors: PhoneGpsErrors) -> tuple[F64, F64]:
    """East and north errors (m) of the receiver's reported fixes against the truth.

    The raw solution is the truth plus the wandering error and white noise; the reported fix
    is the filter's position, so the error includes the filter's lag and corner cutting.
    """
    n, dt_s = len(true_east_m), 1.0 / errors.rate_hz
    out = []
    for truth in (true_east_m, true_north_m):
        raw = truth + second_order_markov(rng, n, dt_s, errors.markov_sigma_m,
                                          errors.markov_tau_s)
        raw += rng.normal(0.0, errors.white_sigma_m, n)
        position, _ = alpha_beta(raw, dt_s, errors.filter_alpha, errors.filter_beta)
        out.append(position - truth)
    return out[0], out[1]


def quantize_deg(values_deg: F64, quantum_deg: float) -> F64:
    """Degrees rounded to whole multiples of ``quantum_deg`` (a logger's 4 decimals: 1e-4)."""
    if not (math.isfinite(quantum_deg) and quantum_deg > 0.0):
        raise ValueError(f"quantum_deg must be a positive number, got {quantum_deg}")
    return np.round(values_deg / quantum_deg) * quantum_deg
