"""The batched constant-velocity model agrees with filterpy object by object."""

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import predict as fp_predict
from filterpy.kalman import update as fp_update

from adamap.mapping import kalman


def test_batched_predict_and_update_agree_with_filterpy():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 10, (5, 4))
    A = rng.normal(0, 1, (5, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    dt = rng.uniform(0.05, 0.5, 5)
    z = x + rng.normal(0, 1, (5, 4))
    R = np.stack([np.diag(rng.uniform(0.1, 1, 4)) for _ in range(5)])
    xb, Pb = kalman.predict(x, P, dt, accel_std_mps2=2.0)
    xu, Pu = kalman.update(xb, Pb, z, R)
    for i in range(5):
        Q = Q_discrete_white_noise(dim=2, dt=dt[i], var=4.0, block_size=2, order_by_dim=False)
        xf, Pf = fp_predict(x[i], P[i], kalman.transition(dt[i]), Q)
        np.testing.assert_allclose(xb[i], xf, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Pb[i], Pf, rtol=1e-9, atol=1e-9)
        xf, Pf = fp_update(xf, Pf, z[i], R[i], np.eye(4))
        np.testing.assert_allclose(xu[i], xf, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(Pu[i], Pf, rtol=1e-7, atol=1e-7)


def test_fused_measurements_equal_sequential_updates():
    rng = np.random.default_rng(1)
    x, P = np.zeros((1, 4)), np.eye(4)[None] * 4.0
    z = rng.normal(0, 1, (3, 4))
    R = np.stack([np.diag(rng.uniform(0.1, 1, 4)) for _ in range(3)])
    zf, Rf = kalman.fuse_measurements(z, R, np.zeros(3, np.int64), num_groups=1)
    x_one, P_one = kalman.update(x, P, zf, Rf)
    x_seq, P_seq = x, P
    for i in range(3):
        x_seq, P_seq = kalman.update(x_seq, P_seq, z[i : i + 1], R[i : i + 1])
    np.testing.assert_allclose(x_one, x_seq, atol=1e-9)
    np.testing.assert_allclose(P_one, P_seq, atol=1e-9)


def test_inv4_matches_numpy():
    rng = np.random.default_rng(2)
    for count in (50, 2000):  # the LAPACK branch and the cofactor branch
        A = rng.normal(0, 1, (count, 4, 4)) + 4 * np.eye(4)
        np.testing.assert_allclose(kalman.inv4(A), np.linalg.inv(A), rtol=1e-8, atol=1e-10)
