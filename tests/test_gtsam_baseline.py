"""The GTSAM factor-graph baseline of tests/bench/accuracy_table.py is itself correct.

On noiseless sensors with a constant gyro bias the graph must return the truth: the attitude
at the keys, the bias, and ω = gyro − bias. A baseline that is subtly wrong would flatter us.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from replay.synth import AttitudeSensor, CameraSensor, GyroSensor, make_drive

gtsam = pytest.importorskip("gtsam", reason="gtsam (the bench extra) is not installed")

_SPEC = importlib.util.spec_from_file_location(
    "gtsam_baseline", Path(__file__).parent / "bench" / "gtsam_baseline.py"
)
gtsam_baseline = importlib.util.module_from_spec(_SPEC)
sys.modules["gtsam_baseline"] = gtsam_baseline  # dataclasses look their module up there
_SPEC.loader.exec_module(gtsam_baseline)

BIAS = np.array([0.01, -0.02, 0.005])


@pytest.fixture(scope="module")
def noiseless():
    drive = make_drive(6.0, seed=3, profile="aggressive")
    imu, _ = AttitudeSensor(noise_std=0.0, phase=0.0).sample(drive, 1)
    gyro, _ = GyroSensor(noise_std=0.0, bias=tuple(BIAS), phase=0.0).sample(drive, 2)
    cam, _ = CameraSensor(noise_std=0.0, flip_probability=0.0, phase=0.0).sample(drive, 3)
    return drive, imu, gyro, cam


def test_noiseless_graph_recovers_attitude_bias_and_rates(noiseless):
    drive, imu, gyro, cam = noiseless
    graph = gtsam_baseline.GtsamAttitudeSmoother(imu, gyro, cam, gyro_sigma=1e-3)
    sol = graph.solve(imu_sigma=1e-3, bias_random_walk=1e-6, camera_sigma=1e-2)
    # Keys sit on the IMU samples (same rate and phase), so the priors are exact; the gyro
    # factors hold the rate at the interval midpoint (linear interpolation of 200 Hz samples:
    # |ω̈| dt²/8 · dt ≈ 1e-9 rad per step): the solution is the truth to ≈ 1e-5 rad.
    truth = drive.attitude(sol.key_times)
    err = (truth.inv() * sol.rotations).magnitude()
    assert err.max() < 1e-4, err.max()
    # The constant bias is observed from the attitude differences: 0.005–0.02 rad/s found to
    # 0.1 % of the smallest component (the midpoint-rate error above over 5 ms steps is
    # ≈ 1e-7 rad/s; seen: 2e-7).
    np.testing.assert_allclose(sol.biases, np.broadcast_to(BIAS, sol.biases.shape), atol=5e-6)
    inside = (gyro.times > 0.5) & (gyro.times < 5.5)
    t = gyro.times[inside]
    om, al = sol.rates(t)
    np.testing.assert_allclose(om, drive.angular_velocity(t), atol=1e-5)  # bias error + interp
    assert np.isnan(al).all()  # the raw corrected gyro has no α
    # A light smoothing spline keeps ω and gives α of the noiseless rate (λ = 1e-9 barely
    # smooths 200 Hz samples of a rate with ~1 Hz content: seen 2e-6 of RMS |α|; allow 1e-3).
    om_s, al_s = sol.rates(t, lam=1e-9)
    np.testing.assert_allclose(om_s, drive.angular_velocity(t), atol=1e-5)
    alpha = drive.angular_acceleration(t)
    assert np.sqrt(np.mean((al_s - alpha) ** 2)) < 1e-3 * np.sqrt(np.mean(alpha**2))


def test_camera_prior_is_robust_and_imu_sigma_weighs_the_imu(noiseless):
    """A 40° camera flip barely moves a Huber-weighted solution; an IMU offset of 2° pulls it
    fully with a tight IMU σ and hardly with a loose one (camera then dominates)."""
    drive, imu, gyro, cam = noiseless
    flip = np.zeros((len(cam), 3))
    flip[60] = [0.0, np.radians(40.0), 0.0]
    flipped_cam = OrientationSamples(
        cam.times, cam.rotations * Rotation.from_rotvec(flip), "camera"
    )
    heading = Rotation.from_rotvec(np.tile([0.0, 0.0, np.radians(2.0)], (len(imu), 1)))
    drifted = OrientationSamples(imu.times, heading * imu.rotations, "imu")
    graph = gtsam_baseline.GtsamAttitudeSmoother(drifted, gyro, flipped_cam, gyro_sigma=1e-3)
    t = graph.key_times
    truth = drive.attitude(t)
    tight = graph.solve(imu_sigma=np.radians(0.01), bias_random_walk=1e-6, camera_sigma=0.01)
    loose = graph.solve(imu_sigma=np.radians(100.0), bias_random_walk=1e-6, camera_sigma=0.01)
    err_tight = np.degrees((truth.inv() * tight.rotations).magnitude())
    err_loose = np.degrees((truth.inv() * loose.rotations).magnitude())
    assert abs(np.median(err_tight) - 2.0) < 0.05  # follows the IMU's 2° heading offset
    # Loose IMU: the camera fixes the heading. The flip keeps a bounded Huber pull (k σ per
    # sample instead of 40°), seen as ≈ 0.005° over the whole drive; a Gaussian camera prior
    # would be pulled by 40°/180 samples ≈ 0.2°. Bounds 0.02° / 0.05°.
    assert np.median(err_loose) < 0.02 and err_loose.max() < 0.05
    # With offset states the tight IMU keeps its shape while the camera fixes the offset.
    offset = graph.solve(
        imu_sigma=np.radians(0.01), bias_random_walk=1e-6, camera_sigma=0.01,
        imu_offset_random_walk=np.radians(0.1),
    )  # fmt: skip
    err_offset = np.degrees((truth.inv() * offset.rotations).magnitude())
    assert np.median(err_offset) < 0.02 and err_offset.max() < 0.05
    # σ_imu = ∞ leaves the IMU out: camera + gyro alone, also unaffected by the offset.
    no_imu = graph.solve(imu_sigma=np.inf, bias_random_walk=1e-6, camera_sigma=0.01)
    err_no_imu = np.degrees((truth.inv() * no_imu.rotations).magnitude())
    assert np.median(err_no_imu) < 0.02 and err_no_imu.max() < 0.05
