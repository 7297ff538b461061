"""The along-track check against the wheel odometer: the part of a drift the references absorb."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from test_consistency import WIDE, straight_drive

from gpsguard.artifacts import CalibrationFileError, bundled_path, consistency_from_dict
from gpsguard.core.consistency import (
    ODOMETER_MIN_LEARNT_M,
    AlongLevel,
    ConsistencyCalibration,
    ConsistencyCheck,
    ErrorModel,
    HorizonLimits,
    OdometerModel,
    OdometerScale,
    Persistence,
)
from gpsguard.core.detector import AttackType, Detector
from gpsguard.core.monitor import GPSGUARD_LATCHED, GpsFix, Monitor
from gpsguard.core.motion import MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor
from gpsguard_tools.calibrate_consistency import (
    ConsistencySamples,
    fit_odometer_model,
    leveled_along_z,
    persistent_along_z,
)

BLIND = 1e9
"""A z threshold and CUSUM level nothing reaches: the horizons' own tests are off."""
MODEL = ErrorModel(gps_noise_m=5.0, distance_sigma=0.002, bias_sigma_rps=1e-4,
                   track_distance_sigma=0.002)
"""A metre-level receiver's noise: the latched track's tolerance is then at least 21 m
(3 σ of two fixes), so only the along-track check's own clearing rule keeps a drift latched
for its first minute."""
ODOMETER = OdometerModel(noise_m=0.2, distance_sigma=0.001, learn_var=0.0, persist_s=3.0)


def calibration(odometer: OdometerModel | None = ODOMETER,
                mean_z2: float = 0.0) -> ConsistencyCalibration:
    threshold = 4.0 if odometer is not None else math.inf
    return ConsistencyCalibration(MODEL, (HorizonLimits(10.0, BLIND, 1.0, BLIND, threshold,
                                                        mean_z2),
                                          HorizonLimits(60.0, BLIND, 1.0, BLIND, threshold,
                                                        mean_z2)),
                                  odometer)


def monitor(odometer: OdometerModel | None = ODOMETER, mean_z2: float = 0.0) -> Monitor:
    return Monitor(Detector(WIDE), config=GPSGUARD_LATCHED,
                   consistency=calibration(odometer, mean_z2))


# the check needs the scale learnt over 1 km, from fixes older than the longest horizon (60 s)
# and after the 30 s warm-up: at 10 m/s that is 190 s into the drive
ONSET_S = 240.0


def along_drift(t: float) -> tuple[float, float]:
    return (0.3 * max(0.0, t - ONSET_S), 0.0)  # 0.3 m/s east, along the track


def test_an_along_track_drift_is_caught_by_the_odometer_and_stays_latched() -> None:
    checked = monitor()
    verdicts = straight_drive(checked, 400.0, along_drift, speedometer=1.02)
    assert not any(v.alarm for v in verdicts if v.t_s <= ONSET_S)
    first = next(v for v in verdicts if v.alarm)
    # 0.3 m/s gets over 4 σ (σ ≈ 0.2 m ⊕ 0.1 % of the distance) within seconds, plus 3 s
    assert ONSET_S < first.t_s < ONSET_S + 10.0
    assert first.latched is AttackType.SMALL_BIAS and not first.anomalous
    assert all(v.alarm for v in verdicts if v.t_s >= first.t_s)
    # the speedometer reads 2 % high: the scale is learnt from the GPS, not assumed
    assert checked.consistency is not None
    assert checked.consistency.odometer.scale == pytest.approx(1 / 1.02, rel=1e-3)
    assert checked.consistency.odometer.learnt_m >= ODOMETER_MIN_LEARNT_M
    # without the odometer check the same horizons see nothing of it
    assert not any(v.alarm for v in straight_drive(monitor(None), 400.0, along_drift,
                                                   speedometer=1.02))


def test_a_latch_the_odometer_raised_clears_only_once_it_agrees_again() -> None:
    def ramp_and_hold(t: float) -> tuple[float, float]:  # 2 m ahead in 10 s, then held
        return (min(2.0, 0.2 * max(0.0, t - ONSET_S)), 0.0)

    verdicts = straight_drive(monitor(), 400.0, ramp_and_hold)
    first = next(v for v in verdicts if v.alarm)
    assert ONSET_S < first.t_s < ONSET_S + 10.0 and first.consistency_test == "along-track"
    # the latched track's 21 m tolerance and the horizons agree at once (it would clear
    # agree_s = 3 s later), but the along-track z, comparing with the fixes from before the
    # alarm, stays over its threshold until the offset stops growing and the comparisons
    # reach back far enough that what is left of it is ordinary
    (cleared,) = [v for v in verdicts if v.cleared]
    assert cleared.cleared is not None
    assert cleared.t_s > first.t_s + 6.0
    assert all(v.alarm for v in verdicts if first.t_s <= v.t_s < cleared.t_s)
    z = re.search(r"consistency z ([0-9.]+) of its threshold", cleared.cleared)
    assert z is not None and float(z.group(1)) <= 1.0


def test_a_step_shorter_than_persist_s_raises_no_alarm() -> None:
    def step(t: float) -> tuple[float, float]:
        # 2 m ahead along the track for 0.4 s, in and out over 0.8 s each (2.5 m/s: no
        # 0.1 s epoch is off by the per-epoch thresholds' 5 m or 5 m/s); over 4 σ for 1.3 s
        u = t - ONSET_S
        return (2.0 * max(0.0, min(1.0, u / 0.8, (2.0 - u) / 0.8)), 0.0)

    assert not any(v.alarm for v in straight_drive(monitor(), 300.0, step))
    # the control: the same step counts at once without the persistence
    eager = OdometerModel(ODOMETER.noise_m, ODOMETER.distance_sigma, 0.0, persist_s=0.0)
    alarms = [v for v in straight_drive(monitor(eager), 300.0, step) if v.alarm]
    assert alarms and ONSET_S < alarms[0].t_s <= ONSET_S + 1.0
    assert not alarms[0].anomalous


def test_the_scale_learns_only_from_fixes_older_than_its_delay() -> None:
    scale = OdometerScale(delay_s=60.0)
    for k in range(100):
        scale.add(float(k), 9.9, 10.0)  # a speedometer 1 % over
    scale.advance(59.5)
    assert scale.learnt_m == 0.0 and scale.scale == 1.0
    scale.advance(70.0)
    assert scale.learnt_m == pytest.approx(110.0, rel=0.01)  # 11 fixes, barely forgotten
    assert scale.scale == pytest.approx(0.99)
    scale.forget_pending()  # an alarm: the fixes not yet learnt are suspect
    scale.advance(1000.0)
    assert scale.learnt_m == pytest.approx(110.0, rel=0.01)


def test_the_along_track_sum_cancels_the_receiver_noise_over_untrusted_fixes_and_stops() -> None:
    """A fix's noise enters one step and leaves with the next; the sum over every fix keeps
    only the noise of its two ends. Leaving out the steps of fixes not trusted, or projecting
    a standing car's noise on its prediction's random direction, sums it up instead."""
    check = ConsistencyCheck(calibration())
    check.reference.heading_known = True
    check._warm_s = 1e9  # past the warm-up
    rng = np.random.default_rng(7)
    east, worst = 0.0, 0.0
    for k in range(1, 5001):  # 100 s east at 10 m/s, 100 s standing, 300 s east
        t = 0.1 * k
        standing = 1000 < k <= 2000
        step = 0.0 if standing else 1.0
        east += step
        # standing, the prediction is a few mm in no particular direction (as the MLP's)
        predicted = tuple(rng.normal(0.0, 0.003, 2)) if standing else (step, 0.0)
        check.advance(check.reference, np.zeros(1), np.array([[step, 0.0]]), 0.0, 0.1,
                      standing, predicted, 1.02 * step)  # the speedometer 2 % over
        noisy = (east + rng.normal(0.0, 0.5), rng.normal(0.0, 0.5))
        result = check.judge(t, *noisy, max_gap_s=2.0)
        if t > 260.0:  # the 60 s comparisons reach across the standstill
            worst = max([worst] + [abs(h.along_residual_m) for h in result.horizons])
        check.on_fix(t, *noisy, clean=True, trusted=k % 3 != 0, max_gap_s=2.0)
    # the scale is learnt over about 2.9 km (what the memory keeps of 3.4 km driven 60 s
    # and more ago): the noise of two fixes is 0.02 % of it
    assert check.odometer.learnt_m > 2500.0
    assert check.odometer.scale == pytest.approx(1 / 1.02, rel=1e-3)
    # a comparison holds the noise of its two fixes, σ 0.7 m (summed over the fixes left
    # out, or over the standstill's, it reached 11–15 m on three seeds)
    assert 0.0 < worst < 5.0


def test_a_drives_along_track_level_learns_from_old_fixes_and_ignores_jumps() -> None:
    def level(*zs: float, mean_z2: float = 0.25) -> AlongLevel:
        lv = AlongLevel(mean_z2, delay_s=60.0, prior_n=600.0, memory_n=6000.0, floor=0.3)
        for k, z in enumerate(zs):
            lv.add(0.1 * k, z)
        return lv

    quiet = level(*[0.2] * 3000)  # z² 0.04 against the calibration's 0.25
    quiet.advance(59.9)  # a fix teaches nothing until it is 60 s old
    assert quiet.level == pytest.approx(1.0)
    quiet.advance(300.0 + 60.0)  # ...then counts against the prior's 600 comparisons
    assert 0.45 < quiet.level < 0.6
    noisy = level(*[2.0] * 3000)
    noisy.advance(1e9)
    assert 1.8 < noisy.level <= 2.0  # z² counts 1 at most: √(1 / 0.25) and the prior
    jump = level(*[0.2] * 2990, *[50.0] * 10)  # a multipath jump is not the receiver
    jump.advance(1e9)
    assert jump.level < 0.6
    perfect = level(*[0.0] * 30000)
    perfect.advance(1e9)
    assert perfect.level == 0.3  # never below the floor
    pending = level(*[0.2] * 3000)
    pending.forget_pending()  # an alarm: what is not yet learnt may be the attack
    pending.advance(1e9)
    assert pending.level == pytest.approx(1.0)
    assert level(*[0.2] * 3000, mean_z2=0.0).level == 1.0  # no prior: the calibrated σ


def test_a_quiet_receiver_gets_its_own_along_track_level() -> None:
    """An along-track step too small for the calibrated σ is caught on a drive whose
    receiver is quieter than the calibration drives' (here a perfect one)."""
    onset = 600.0

    def step(t: float) -> tuple[float, float]:  # 0.5 m ahead in 5 s, then held
        return (min(0.5, 0.1 * max(0.0, t - onset)), 0.0)

    leveled = monitor(mean_z2=0.25)
    verdicts = straight_drive(leveled, 700.0, step)
    assert leveled.consistency is not None
    assert all(0.3 <= lv.level < 0.4 for lv in leveled.consistency.levels)
    alarms = [v for v in verdicts if v.alarm]
    assert alarms and onset < alarms[0].t_s < onset + 10.0
    assert alarms[0].consistency_test == "along-track"
    # the calibrated σ at 10 s (0.2 m ⊕ 0.1 % of 100 m) needs 0.9 m for its threshold of 4
    assert not any(v.alarm for v in straight_drive(monitor(), 700.0, step))


def test_the_calibration_replays_the_level_as_the_check_runs_it() -> None:
    """The along-track thresholds are set on each calibration drive's z over its own level:
    the replay must give the z the check judges."""
    rng = np.random.default_rng(3)
    checked = monitor(mean_z2=0.25)
    seen: dict[float, list[tuple[float, float, float]]] = {10.0: [], 60.0: []}
    fe, dr = MotionFrontEnd(), DeadReckoningPredictor()
    for k in range(1, 5001):  # east at 10 m/s, 2 cm of GPS noise per axis: every fix trusted
        t = 0.1 * k
        motion = fe.process(np.full(10, 10.0), np.zeros(10))
        checked.update(motion, dr.predict_body(motion.features),
                       GpsFix(t, 10.0 * t + rng.normal(0.0, 0.02), rng.normal(0.0, 0.02)))
        result = checked.last_consistency
        for h in result.horizons if result is not None else ():
            if h.along_z > 0.0:
                seen[h.horizon_s].append((t, h.along_z * h.along_level, h.along_z))
    for rows in seen.values():
        times, calibrated, judged = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
        assert np.ptp(judged / calibrated) > 0.1  # the level did move
        np.testing.assert_allclose(leveled_along_z(calibrated, times, 0.25, 60.0), judged,
                                   rtol=1e-9)


def test_a_test_persists_once_every_value_since_one_persist_s_old_is_over() -> None:
    """The least value since the newest one at least persist_s old: over a threshold
    exactly when the test has been over it that long, comparisons missing or not."""
    p = Persistence(3.0)
    values = [(0.0, 5.0), (1.0, 4.0), (2.0, 6.0), (3.0, 7.0), (4.0, 1.0), (5.0, 9.0),
              (6.0, 8.0), (7.0, 8.0), (8.0, 8.0), (12.0, 2.0)]
    got = [p.update(t, v) for t, v in values]
    assert got == [None, None, None, 4.0, 1.0, 1.0, 1.0, 1.0, 8.0, 2.0]
    p.clear()
    assert p.update(13.0, 9.0) is None
    assert Persistence(0.0).update(0.0, 3.0) == 3.0


def test_the_persistent_z_is_the_least_over_persist_s() -> None:
    t = np.arange(0.0, 30.0, 0.1)
    z = np.where((t > 10.0) & (t < 12.0), 9.0, 1.0)  # a 2 s spike
    z[(t > 20.0) & (t < 26.0)] = 5.0  # a 6 s rise
    sigma = OdometerModel(1.0, 0.0, 0.0, persist_s=3.0)
    s = ConsistencySamples("x", np.full(t.size, 60.0), z, np.zeros(t.size), np.zeros(t.size),
                           t, np.zeros((t.size, 2)), np.zeros((t.size, 2)),
                           np.full(t.size, 60.0), np.zeros(t.size, dtype=bool), z,
                           np.zeros(t.size), np.full(t.size, 1000.0), t)
    held = persistent_along_z(s, 60.0, sigma)
    assert held.max() == pytest.approx(5.0)  # the spike never lasted 3 s
    assert held[(t > 10.0) & (t < 12.0)].max() == pytest.approx(1.0)
    eager = persistent_along_z(s, 60.0, OdometerModel(1.0, 0.0, 0.0))
    assert eager.max() == pytest.approx(9.0)


def test_the_along_track_calibration_keeps_the_comparisons_just_after_a_gap() -> None:
    """Comparisons with a fix from a gap's settling time get the horizons' gap σ, but the
    along-track check judges them as any other: its calibration must see them too."""
    t = np.arange(0.0, 30.0, 0.1)
    settling = (t > 20.0) & (t < 26.0)
    a = np.where(settling, 5.0, 1.0)

    def samples(along: np.ndarray) -> ConsistencySamples:
        n = t.size
        return ConsistencySamples("x", np.full(n, 60.0), along, np.zeros(n), np.zeros(n), t,
                                  np.zeros((n, 2)), np.zeros((n, 2)), np.full(n, 60.0),
                                  settling, along, np.zeros(n), np.full(n, 1000.0), t)

    judged = samples(a)
    assert judged.gaps().any()
    held = persistent_along_z(judged, 60.0, OdometerModel(1.0, 0.0, 0.0, persist_s=3.0))
    assert held.max() == pytest.approx(5.0)
    fitted = fit_odometer_model([judged], 3.0)
    without = fit_odometer_model([samples(np.where(settling, np.nan, a))], 3.0)
    assert fitted is not None and without is not None
    assert fitted.noise_m == pytest.approx(5.0) and without.noise_m == pytest.approx(1.0)


def test_the_odometer_section_is_optional_and_checked(tmp_path: Path) -> None:
    document = json.loads(bundled_path("calibration-consumer.json").read_text())
    good = document["predictors"]["mlp"]["consistency"]
    loaded = consistency_from_dict(good, "x")
    assert loaded.odometer is not None and loaded.odometer.persist_s > 0.0
    assert all(math.isfinite(h.odometer_threshold) for h in loaded.horizons)
    assert all(0.0 < h.odometer_mean_z2 < 1.0 for h in loaded.horizons)
    # a file from before the check: no section, no thresholds, the check is off
    old = {k: v for k, v in good.items() if k != "odometer"}
    old["horizons"] = [{k: v for k, v in h.items()
                        if k not in ("odometer_threshold", "odometer_mean_z2")}
                       for h in good["horizons"]]
    off = consistency_from_dict(old, "x")
    assert off.odometer is None and all(h.odometer_threshold == math.inf for h in off.horizons)
    assert all(h.odometer_mean_z2 == 0.0 for h in off.horizons)  # no per-drive level
    for change, message in (({"odometer": []}, "odometer: must be an object"),
                            ({"odometer": {**good["odometer"], "noise_m": 0.0}},
                             "odometer.noise_m: must be positive"),
                            ({"odometer": {k: v for k, v in good["odometer"].items()
                                           if k != "learn_var"}},
                             "odometer: missing 'learn_var'")):
        with pytest.raises(CalibrationFileError, match=message):
            consistency_from_dict({**good, **change}, "x")
    bad = {**good, "horizons": [{**good["horizons"][0], "odometer_threshold": -1.0},
                                good["horizons"][1]]}
    with pytest.raises(CalibrationFileError, match="odometer_threshold: must be positive"):
        consistency_from_dict(bad, "x")
    bad = {**good, "horizons": [good["horizons"][0],
                                {**good["horizons"][1], "odometer_mean_z2": -0.1}]}
    with pytest.raises(CalibrationFileError, match="odometer_mean_z2: must be at least 0"):
        consistency_from_dict(bad, "x")
