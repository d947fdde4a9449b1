"""The IMU noise model: block draws give the very values of one draw per sample, in order."""

from __future__ import annotations

import numpy as np

from stability_nav.envs.sensors import ImuModel, ImuNoise


def test_block_drawn_noise_equals_per_sample_draws_bit_for_bit():
    noise = ImuNoise()
    model = ImuModel(noise, np.random.default_rng(7))
    rng = np.random.default_rng(7)  # the reference: biases, then gyro xyz and accel xyz per sample
    gyro_bias = rng.normal(0.0, noise.gyro_bias_std_radps, 3)
    accel_bias = rng.normal(0.0, noise.accel_bias_std_mps2, 3)
    g0, a0 = np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.1, 9.8])
    for _ in range(2 * ImuModel.BLOCK + 5):  # across block boundaries
        gyro, accel = model.sample(g0, a0)
        np.testing.assert_array_equal(gyro, g0 + gyro_bias + rng.normal(0.0, noise.gyro_std_radps, 3))
        np.testing.assert_array_equal(accel, a0 + accel_bias + rng.normal(0.0, noise.accel_std_mps2, 3))


def test_samples_of_many_means_at_once_equal_one_at_a_time():
    noise = ImuNoise()
    one, many = ImuModel(noise, np.random.default_rng(3)), ImuModel(noise, np.random.default_rng(3))
    means = np.random.default_rng(4).normal(0.0, 1.0, (3 * ImuModel.BLOCK, 6))
    got = np.concatenate([many.sample_means(means[i : i + n]) for i, n in ((0, 5), (5, 300), (305, 463))])
    want = np.array([np.concatenate(one.sample(m[:3], m[3:])) for m in means])  # across block boundaries
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.concatenate(many.sample_mean(means[0])), np.concatenate(one.sample_mean(means[0])))
