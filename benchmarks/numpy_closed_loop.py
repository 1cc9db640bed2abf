"""The Case-2 closed loop (AFxNTSM, paper arm, fault gain on joint 2) in plain NumPy.

What a competent user writes instead of this project: the same equations,
vectorised over a batch with NumPy arrays of shape (B,), and a classical RK4
loop. Used by the benchmark harness as the baseline, and as an independent
reference implementation (it shares no code with `afxntsm_jax`).
"""

import numpy as np

G_ACC = 9.8
L1, R1, R2, J1, J2 = 1.0, 0.5, 0.85, 5.0, 5.0
TRUE_M, NOM_M = (0.5, 1.5), (0.4, 1.2)
TH1, TH2, ETA1, ETA2 = 6.0, 1.0, 0.8, 1.5
GA1, GA2, GA10, GA20 = 50.0, 50.0, 0.65, 1.5
LAM = np.array([20.0, 20.0, 20.0])


def _model(m, q2, c1, c12, s2, dq1, dq2):
    m1, m2 = m
    a = m2 * R2 * L1 * np.cos(q2)
    m11 = m1 * R1**2 + m2 * (L1**2 + R2**2) + 2 * a + J1 + J2
    m12 = m2 * R2**2 + a + J2
    m22 = m2 * R2**2 + J2
    h = m2 * R2 * L1 * s2
    c_1 = -h * dq1 * dq2 - h * (dq1 + dq2) * dq2
    c_2 = h * dq1**2
    g2 = m2 * R2 * G_ACC * c12
    g1 = (m1 * R1 + m2 * L1) * G_ACC * c1 + g2
    return m11, m12, m22, c_1 + g1, c_2 + g2


def _sig(x, p):
    return np.abs(x) ** p * np.sign(x)


def _pow_or_zero(x, p):
    ax = np.abs(x)
    with np.errstate(divide="ignore"):
        return np.where(ax > 0, ax ** p, 0.0)


def rhs(t, y, t_f, gain2):
    """dy/dt for y = (q1, q2, dq1, dq2, Ξ̂1, Ξ̂2, Ξ̂3), each (B,)."""
    q1, q2, dq1, dq2, x1, x2, x3 = y
    e1t, e4t = np.exp(-t), np.exp(-4 * t)
    qd1, qd2 = 1.45 - 1.4 * e1t + 0.6 * e4t, 1.25 + e1t - 0.5 * e4t
    dqd1, dqd2 = 1.4 * e1t - 2.4 * e4t, -e1t + 2.0 * e4t
    ddqd1, ddqd2 = -1.4 * e1t + 9.6 * e4t, e1t - 8.0 * e4t
    e1, e2 = q1 - qd1, q2 - qd2
    de1, de2 = dq1 - dqd1, dq2 - dqd2
    s_1 = de1 + TH1 * _sig(e1, ETA1) + TH2 * _sig(e1, ETA2)
    s_2 = de2 + TH1 * _sig(e2, ETA1) + TH2 * _sig(e2, ETA2)
    v = []
    nq = np.sqrt(q1**2 + q2**2)
    dq_sq = dq1**2 + dq2**2
    ns = np.sqrt(s_1**2 + s_2**2)
    K = x1 + x2 * nq + x3 * dq_sq
    for e, de, s in ((e1, de1, s_1), (e2, de2, s_2)):
        ds_extra = (TH1 * ETA1 * _pow_or_zero(e, ETA1 - 1) + TH2 * ETA2 * _pow_or_zero(e, ETA2 - 1)) * de
        v.append(ds_extra + K * np.sign(s) + GA1 * _sig(s, GA10) + GA2 * _sig(s, GA20))
    c1, c12, s2 = np.cos(q1), np.cos(q1 + q2), np.sin(q2)
    n11, n12, n22, nb1, nb2 = _model(NOM_M, q2, c1, c12, s2, dq1, dq2)
    a1, a2 = ddqd1 - v[0], ddqd2 - v[1]
    u1 = nb1 + n11 * a1 + n12 * a2
    u2 = nb2 + n12 * a1 + n22 * a2
    fault_on = t >= t_f
    tau1 = u1 + (1 - e1t)
    tau2 = u2 + (1 - e1t) + np.where(fault_on, gain2 * u2, 0.0)
    t11, t12, t22, tb1, tb2 = _model(TRUE_M, q2, c1, c12, s2, dq1, dq2)
    r1, r2 = tau1 - tb1, tau2 - tb2
    det = t11 * t22 - t12 * t12
    ddq1 = (t22 * r1 - t12 * r2) / det
    ddq2 = (t11 * r2 - t12 * r1) / det
    return np.stack([dq1, dq2, ddq1, ddq2, ns / LAM[0], nq * ns / LAM[1], dq_sq * ns / LAM[2]]), (e1, e2)


def simulate_rk4(q0, dq0, t_f, gain2=0.7, t1=10.0, dt=1e-3):
    """RK4 over the batch; returns the RMS of (e1, e2) on the step grid, shape (B, 2)."""
    B = q0.shape[0]
    y = np.concatenate([q0.T, dq0.T, np.zeros((3, B))])
    n = round(t1 / dt)
    sum_e2 = np.zeros((2, B))
    for k in range(n + 1):
        t = k * dt
        k1, (e1, e2) = rhs(t, y, t_f, gain2)
        sum_e2 += np.stack([e1**2, e2**2])
        if k == n:
            break
        k2, _ = rhs(t + dt / 2, y + dt / 2 * k1, t_f, gain2)
        k3, _ = rhs(t + dt / 2, y + dt / 2 * k2, t_f, gain2)
        k4, _ = rhs(t + dt, y + dt * k3, t_f, gain2)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.sqrt(sum_e2 / (n + 1)).T
