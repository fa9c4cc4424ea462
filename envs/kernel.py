"""The compiled engine kernel: the GE-21 surrogate's equations, faults, noise, regulator and GPV
features, written once with numba and run over rows of a batch (one engine or thousands).

Everything that moves an engine lives here; :mod:`fdigym.envs.ge21` holds the constants and the
parameter schedules, :mod:`fdigym.envs.core` the batch's arrays and the episode bookkeeping.

Noise is counter based (:mod:`fdigym.envs.deviates`): an episode's noise does not depend on
the batch it runs in; the pairs of a sample block are listed at :data:`PAIR_SENSOR`.
"""

from __future__ import annotations

import math

import numpy as np

from fdigym._jit import compiled
from fdigym.envs.angles import acos_unit
from fdigym.envs.deviates import normal_pair
from fdigym.faults import apply_faults3
from fdigym.isolation import FIRST_DECLARATION
from fdigym.metrics import Outcome

# -- layouts ---------------------------------------------------------------------------------
#: Columns of the per-row coefficient array (the matrices of :class:`SurrogateParameters`).
COEF_A, COEF_B, COEF_G2, COEF_G3 = 0, 4, 10, 16  # (2, 2), (2, 3), (2, 3), (2, 3), row major
COEF_E3, COEF_H2, COEF_H3 = 22, 25, 28  # (3,) each
COEF_KAPPA, COEF_XSHIFT, COEF_PS3SHIFT, COEF_C3 = 31, 33, 35, 36  # C3: the PS3 row of C
N_COEF = 38
#: Columns of the per-row float state.
S_X, S_XI, S_Z, S_UD, S_Y, S_UR, S_FEAT, S_EFFECT = 0, 2, 5, 8, 11, 14, 17, 29
#: Earliest onset of any fault, of an actuator fault and of a sensor fault (inf: none), and the
#: faulty components as a bit mask (bit ``k``: component ``k``), so that rows without an active
#: fault skip the fault evaluation.
S_ONSET, S_ONSET_U, S_ONSET_Y, S_FAULTY = 35, 36, 37, 38
#: The last actuator outputs saturated (``u``, then ``L tanh(u / L)``): the integration and
#: the readings of one sample see the same outputs unless a fault changes them in between.
S_SAT_U, S_SAT = 39, 42
N_STATE = 45
N_FEATURES = 12
#: Reference lines and sensor planes of the GPV features (fixed, so the loops unroll).
N_LINES, N_PLANES = 6, 2
#: Pairs of deviates in a sample block: sensors N2, N25; sensor PS3, servo WF36; servos STP48,
#: A8; then one pair (rotor N2, rotor N25) of process noise per RK4 substep.
PAIR_SENSOR, PAIR_MIXED, PAIR_SERVO, PAIR_PROCESS = 0, 1, 2, 3
#: Entries of the float configuration vector of :func:`env_step`.
C_DT, C_STEP_PENALTY, C_CORRECT, C_WRONG, C_FALSE_ALARM, C_MISSED = range(6)
C_SENSOR_STD, C_SERVO_STD, C_PROCESS_STD, C_NOISY_READINGS = 6, 9, 12, 14
N_CONFIG = 15
#: Entries of the integer configuration vector.
I_SUBSTEPS, I_MAX_STEPS, I_CLOSED, I_WITH_GPV, I_OBS_MODE = range(5)
N_ICONFIG = 5
#: Observation modes, as codes.
OBS_RAW, OBS_GPV, OBS_BOTH = 0, 1, 2
#: Outcome codes (:class:`fdigym.metrics.Outcome`), and "still running".
CORRECT, WRONG, FALSE_ALARM, MISSED, CORRECT_REJECTION = (int(o) for o in Outcome)
RUNNING = -1

#: Physical range of every actuator output, state and reading, per unit deviation.
LOW, HIGH = -1.0, 1.0
#: Saturation level ``L`` of the nonlinear input terms, per unit.
NONLINEAR_INPUT_LIMIT = 0.3


# -- the surrogate's equations (see fdigym.envs.ge21 for their derivation) ----------------------
@compiled(inline="always")
def _clip(v):
    return LOW if v < LOW else HIGH if v > HIGH else v


@compiled(inline="always")
def saturate(u):
    """``L tanh(u / L)`` with tanh by its (7, 6) Pade approximant (argument clipped at 4.97)."""
    z = u * (1.0 / NONLINEAR_INPUT_LIMIT)
    z = -4.97 if z < -4.97 else 4.97 if z > 4.97 else z
    z2 = z * z
    numerator = z * (135135.0 + z2 * (17325.0 + z2 * (378.0 + z2)))
    return (
        NONLINEAR_INPUT_LIMIT * numerator / (135135.0 + z2 * (62370.0 + z2 * (3150.0 + z2 * 28.0)))
    )


@compiled(inline="always")
def _saturated(fs, i, u0, u1, u2):
    """``saturate`` of the three actuator outputs, from the row's cache when they are the
    outputs it was computed for."""
    if u0 == fs[i, S_SAT_U] and u1 == fs[i, S_SAT_U + 1] and u2 == fs[i, S_SAT_U + 2]:
        return fs[i, S_SAT], fs[i, S_SAT + 1], fs[i, S_SAT + 2]
    v0, v1, v2 = saturate(u0), saturate(u1), saturate(u2)
    fs[i, S_SAT_U], fs[i, S_SAT_U + 1], fs[i, S_SAT_U + 2] = u0, u1, u2
    fs[i, S_SAT], fs[i, S_SAT + 1], fs[i, S_SAT + 2] = v0, v1, v2
    return v0, v1, v2


@compiled(inline="always")
def _drive(c, u0, u1, u2, v0, v1, v2):
    """``B u + G2 v^2 + G3 v^3`` of both torque balances (``v``: saturated inputs)."""
    s0, s1, s2 = v0 * v0, v1 * v1, v2 * v2
    t0, t1, t2 = s0 * v0, s1 * v1, s2 * v2
    d0 = (
        c[COEF_B] * u0
        + c[COEF_B + 1] * u1
        + c[COEF_B + 2] * u2
        + c[COEF_G2] * s0
        + c[COEF_G2 + 1] * s1
        + c[COEF_G2 + 2] * s2
        + c[COEF_G3] * t0
        + c[COEF_G3 + 1] * t1
        + c[COEF_G3 + 2] * t2
    )
    d1 = (
        c[COEF_B + 3] * u0
        + c[COEF_B + 4] * u1
        + c[COEF_B + 5] * u2
        + c[COEF_G2 + 3] * s0
        + c[COEF_G2 + 4] * s1
        + c[COEF_G2 + 5] * s2
        + c[COEF_G3 + 3] * t0
        + c[COEF_G3 + 4] * t1
        + c[COEF_G3 + 5] * t2
    )
    return d0, d1


@compiled(inline="always")
def _derivative(c, x0, x1, d0, d1):
    """``dx/dt = A (x - x_shift) - kappa x^2 + drive``."""
    e0, e1 = x0 - c[COEF_XSHIFT], x1 - c[COEF_XSHIFT + 1]
    f0 = c[COEF_A] * e0 + c[COEF_A + 1] * e1 - c[COEF_KAPPA] * x0 * x0 + d0
    f1 = c[COEF_A + 2] * e0 + c[COEF_A + 3] * e1 - c[COEF_KAPPA + 1] * x1 * x1 + d1
    return f0, f1


@compiled(inline="always")
def _ps3(c, x0, x1, u0, u1, u2, v0, v1, v2):
    y = c[COEF_C3] * x0 + c[COEF_C3 + 1] * x1 + c[COEF_PS3SHIFT]
    s0, s1, s2 = v0 * v0, v1 * v1, v2 * v2
    y += c[COEF_E3] * u0 + c[COEF_H2] * s0 + c[COEF_H3] * (s0 * v0)
    y += c[COEF_E3 + 1] * u1 + c[COEF_H2 + 1] * s1 + c[COEF_H3 + 1] * (s1 * v1)
    y += c[COEF_E3 + 2] * u2 + c[COEF_H2 + 2] * s2 + c[COEF_H3 + 2] * (s2 * v2)
    return y


@compiled
def state_derivative_rows(coef, x, u, out):
    """``out[i] = dx/dt`` of row ``i`` at states ``x (n, 2)`` and actuator outputs ``u (n, 3)``."""
    for i in range(x.shape[0]):
        c = coef[i]
        d0, d1 = _drive(
            c, u[i, 0], u[i, 1], u[i, 2], saturate(u[i, 0]), saturate(u[i, 1]), saturate(u[i, 2])
        )
        out[i, 0], out[i, 1] = _derivative(c, x[i, 0], x[i, 1], d0, d1)


@compiled
def outputs_rows(coef, x, u, out):
    """``out[i] = y`` (N2, N25, PS3) of row ``i``, before noise, faults and saturation."""
    for i in range(x.shape[0]):
        c = coef[i]
        out[i, 0], out[i, 1] = x[i, 0], x[i, 1]
        out[i, 2] = _ps3(
            c,
            x[i, 0],
            x[i, 1],
            u[i, 0],
            u[i, 1],
            u[i, 2],
            saturate(u[i, 0]),
            saturate(u[i, 1]),
            saturate(u[i, 2]),
        )


@compiled
def steady_state_rows(coef, u, iterations, out):
    """Equilibrium states ``out (n, 2)`` at constant actuator outputs ``u (n, 3)`` (Newton from
    the linear solution, stopped when a step no longer changes the state)."""
    for i in range(u.shape[0]):
        c = coef[i]
        d0, d1 = _drive(
            c, u[i, 0], u[i, 1], u[i, 2], saturate(u[i, 0]), saturate(u[i, 1]), saturate(u[i, 2])
        )
        a00, a01, a10, a11 = c[COEF_A], c[COEF_A + 1], c[COEF_A + 2], c[COEF_A + 3]
        # Linear start: A (x - x_shift) + d = 0.
        r0 = a00 * c[COEF_XSHIFT] + a01 * c[COEF_XSHIFT + 1] - d0
        r1 = a10 * c[COEF_XSHIFT] + a11 * c[COEF_XSHIFT + 1] - d1
        det = a00 * a11 - a01 * a10
        x0, x1 = (a11 * r0 - a01 * r1) / det, (a00 * r1 - a10 * r0) / det
        for _ in range(iterations):
            f0, f1 = _derivative(c, x0, x1, d0, d1)
            j00, j11 = a00 - 2.0 * c[COEF_KAPPA] * x0, a11 - 2.0 * c[COEF_KAPPA + 1] * x1
            det = j00 * j11 - a01 * a10
            s0, s1 = (j11 * f0 - a01 * f1) / det, (j00 * f1 - a10 * f0) / det
            x0, x1 = x0 - s0, x1 - s1
            if abs(s0) < 1e-15 and abs(s1) < 1e-15:
                break
        out[i, 0], out[i, 1] = x0, x1


# -- one row: readings, integration, regulator, GPV --------------------------------------------
@compiled(inline="always")
def _read(i, steps, fs, coef, fint, ffl, cfg, noise):
    """Readings of row ``i`` at sample ``steps[i]`` for the commands in its state: sensor
    readings (true outputs, ``noise``, sensor faults, saturation) and servo-sensor readings
    (``noise``: the six deviates of :func:`_reading_noise`)."""
    c = coef[i]
    k = steps[i]
    t = k * cfg[C_DT]
    ud0, ud1, ud2 = fs[i, S_UD], fs[i, S_UD + 1], fs[i, S_UD + 2]
    u0, u1, u2 = ud0, ud1, ud2
    if t >= fs[i, S_ONSET_U]:
        u0, u1, u2 = apply_faults3(fint, ffl, i, t, 0, ud0, ud1, ud2)
        u0, u1, u2 = _clip(u0), _clip(u1), _clip(u2)
    x0, x1 = fs[i, S_X], fs[i, S_X + 1]
    y0, y1 = x0, x1
    v0, v1, v2 = _saturated(fs, i, u0, u1, u2)
    y2 = _ps3(c, x0, x1, u0, u1, u2, v0, v1, v2)
    n0, n1, n2, n3, n4, n5 = noise
    y0 += cfg[C_SENSOR_STD] * n0
    y1 += cfg[C_SENSOR_STD + 1] * n1
    y2 += cfg[C_SENSOR_STD + 2] * n2
    r0 = ud0 + cfg[C_SERVO_STD] * n3
    r1 = ud1 + cfg[C_SERVO_STD + 1] * n4
    r2 = ud2 + cfg[C_SERVO_STD + 2] * n5
    f0, f1, f2 = y0, y1, y2
    if t >= fs[i, S_ONSET_Y]:
        f0, f1, f2 = apply_faults3(fint, ffl, i, t, 3, y0, y1, y2)
    f0, f1, f2 = _clip(f0), _clip(f1), _clip(f2)
    fs[i, S_Y], fs[i, S_Y + 1], fs[i, S_Y + 2] = f0, f1, f2
    fs[i, S_EFFECT], fs[i, S_EFFECT + 1], fs[i, S_EFFECT + 2] = u0 - ud0, u1 - ud1, u2 - ud2
    fs[i, S_EFFECT + 3] = f0 - _clip(y0)
    fs[i, S_EFFECT + 4] = f1 - _clip(y1)
    fs[i, S_EFFECT + 5] = f2 - _clip(y2)
    fs[i, S_UR], fs[i, S_UR + 1], fs[i, S_UR + 2] = _clip(r0), _clip(r1), _clip(r2)


@compiled(inline="always")
def _reading_noise(key, k, cfg, substeps):
    """The six deviates of the readings at sample ``k`` (sensors, then servo sensors), zeros
    for a noise-free engine."""
    if cfg[C_NOISY_READINGS] == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    block = np.uint64(k) * np.uint64(PAIR_PROCESS + substeps)
    n0, n1 = normal_pair(key, block + np.uint64(PAIR_SENSOR))
    n2, n3 = normal_pair(key, block + np.uint64(PAIR_MIXED))
    n4, n5 = normal_pair(key, block + np.uint64(PAIR_SERVO))
    return n0, n1, n2, n3, n4, n5


@compiled(inline="always")
def _integrate(i, steps, key, fs, coef, fint, ffl, cfg, substeps):
    """RK4 from sample ``steps[i]`` to the next, the commanded outputs held (zero-order hold)
    with the actuator faults evaluated at the start; process noise after each substep."""
    c = coef[i]
    k = steps[i]
    t = k * cfg[C_DT]
    h = cfg[C_DT] / substeps
    u0, u1, u2 = fs[i, S_UD], fs[i, S_UD + 1], fs[i, S_UD + 2]
    if t >= fs[i, S_ONSET_U]:
        u0, u1, u2 = apply_faults3(fint, ffl, i, t, 0, u0, u1, u2)
        u0, u1, u2 = _clip(u0), _clip(u1), _clip(u2)
    v0, v1, v2 = _saturated(fs, i, u0, u1, u2)
    d0, d1 = _drive(c, u0, u1, u2, v0, v1, v2)
    x0, x1 = fs[i, S_X], fs[i, S_X + 1]
    noisy = cfg[C_PROCESS_STD] != 0.0 or cfg[C_PROCESS_STD + 1] != 0.0
    block = np.uint64(k + 1) * np.uint64(PAIR_PROCESS + substeps)
    for j in range(substeps):
        a0, a1 = _derivative(c, x0, x1, d0, d1)
        b0, b1 = _derivative(c, x0 + 0.5 * h * a0, x1 + 0.5 * h * a1, d0, d1)
        c0, c1 = _derivative(c, x0 + 0.5 * h * b0, x1 + 0.5 * h * b1, d0, d1)
        e0, e1 = _derivative(c, x0 + h * c0, x1 + h * c1, d0, d1)
        x0 = x0 + (h / 6.0) * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
        x1 = x1 + (h / 6.0) * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
        if noisy:
            w0, w1 = normal_pair(key[i], block + np.uint64(PAIR_PROCESS + j))
            x0 += cfg[C_PROCESS_STD] * w0
            x1 += cfg[C_PROCESS_STD + 1] * w1
        x0, x1 = _clip(x0), _clip(x1)
    fs[i, S_X], fs[i, S_X + 1] = x0, x1


@compiled(inline="always")
def _regulate(i, fs, gains, dt):
    """The LQ servo: ``u_d = -K_x y_12 - K_i xi`` (saturated), then ``xi -= dt y``."""
    y0, y1, y2 = fs[i, S_Y], fs[i, S_Y + 1], fs[i, S_Y + 2]
    for r in range(3):
        u = -(gains[r, 0] * y0 + gains[r, 1] * y1) - (
            gains[r, 2] * fs[i, S_XI]
            + gains[r, 3] * fs[i, S_XI + 1]
            + gains[r, 4] * fs[i, S_XI + 2]
        )
        fs[i, S_UD + r] = _clip(u)
    fs[i, S_XI] -= dt * y0
    fs[i, S_XI + 1] -= dt * y1
    fs[i, S_XI + 2] -= dt * y2


@compiled(inline="always")
def _gpv_features(i, fs, p0, p1, p2, lines, planes):
    """GPV, its norm and its angles to the reference lines and sensor planes (radians)."""
    norm = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    scale = 1.0 / norm if norm > 0.0 else 0.0  # a zero GPV is at pi/2 of everything
    fs[i, S_FEAT], fs[i, S_FEAT + 1], fs[i, S_FEAT + 2], fs[i, S_FEAT + 3] = p0, p1, p2, norm
    for r in range(N_LINES):
        cosine = abs(lines[r, 0] * p0 + lines[r, 1] * p1 + lines[r, 2] * p2) * scale
        fs[i, S_FEAT + 4 + r] = acos_unit(min(cosine, 1.0))
    for r in range(N_PLANES):
        a = planes[2 * r, 0] * p0 + planes[2 * r, 1] * p1 + planes[2 * r, 2] * p2
        b = planes[2 * r + 1, 0] * p0 + planes[2 * r + 1, 1] * p1 + planes[2 * r + 1, 2] * p2
        fs[i, S_FEAT + 10 + r] = acos_unit(min(math.sqrt(a * a + b * b) * scale, 1.0))


@compiled(inline="always")
def _affine(m, r, z0, z1, z2, w):
    """Row ``r`` of ``m @ [z; w]`` for a filter state ``z`` (3) and inputs ``w`` (6)."""
    acc = m[r, 0] * z0 + m[r, 1] * z1 + m[r, 2] * z2
    for j in range(6):
        acc += m[r, 3 + j] * w[j]
    return acc


@compiled(inline="always")
def _gpv_step(i, fs, gpv_out, gpv_state, lines, planes, at_rest):
    """One sample of the discretized GPV filter on ``[y; u_d reading]``: output, then state
    (or, at reset, the state at rest for constant inputs: ``gpv_state`` is then that map)."""
    w = (fs[i, S_Y], fs[i, S_Y + 1], fs[i, S_Y + 2], fs[i, S_UR], fs[i, S_UR + 1], fs[i, S_UR + 2])
    if at_rest:
        for r in range(3):
            fs[i, S_Z + r] = _affine(gpv_state, r, 0.0, 0.0, 0.0, w)
    z0, z1, z2 = fs[i, S_Z], fs[i, S_Z + 1], fs[i, S_Z + 2]
    p0 = _affine(gpv_out, 0, z0, z1, z2, w)
    p1 = _affine(gpv_out, 1, z0, z1, z2, w)
    p2 = _affine(gpv_out, 2, z0, z1, z2, w)
    if not at_rest:
        fs[i, S_Z] = _affine(gpv_state, 0, z0, z1, z2, w)
        fs[i, S_Z + 1] = _affine(gpv_state, 1, z0, z1, z2, w)
        fs[i, S_Z + 2] = _affine(gpv_state, 2, z0, z1, z2, w)
    _gpv_features(i, fs, p0, p1, p2, lines, planes)


@compiled(inline="always")
def _observe(i, fs, mode, feat_low, feat_high, obs):
    """Row ``i``'s observation (float32): readings, GPV features clipped to their bounds."""
    col = 0
    if mode != OBS_GPV:
        for j in range(3):
            obs[i, j] = fs[i, S_Y + j]
            obs[i, 3 + j] = fs[i, S_UR + j]
        col = 6
    if mode != OBS_RAW:
        for j in range(4):  # p and |p| are clipped to their bounds
            v = fs[i, S_FEAT + j]
            obs[i, col + j] = (
                feat_low[j] if v < feat_low[j] else feat_high[j] if v > feat_high[j] else v
            )
        for j in range(4, N_FEATURES):  # angles lie in [0, pi/2], their bounds, already
            obs[i, col + j] = fs[i, S_FEAT + j]


@compiled(inline="always")
def _judge(i, action, steps, fs, cfg, max_steps):
    """Outcome code and reward of row ``i`` after a step with ``action``."""
    t = steps[i] * cfg[C_DT]
    onset = fs[i, S_ONSET]
    active = t >= onset
    if action > 0:
        if not active:
            return FALSE_ALARM, cfg[C_FALSE_ALARM]
        if (int(fs[i, S_FAULTY]) >> (action - FIRST_DECLARATION)) & 1:
            return CORRECT, cfg[C_CORRECT]
        return WRONG, cfg[C_WRONG]
    reward = -cfg[C_STEP_PENALTY] if active else 0.0
    if steps[i] >= max_steps:
        if active:
            return MISSED, reward + cfg[C_MISSED]
        return CORRECT_REJECTION, reward
    return RUNNING, reward


# -- batch entry points ------------------------------------------------------------------------
@compiled
def env_reset_rows(
    rows,
    steps,
    key,
    fs,
    coef,
    fint,
    ffl,
    cfg,
    icfg,
    gpv_out,
    gpv_rest,
    lines,
    planes,
    feat_low,
    feat_high,
    obs,
):
    """First readings, GPV filter at rest and first observation of freshly set ``rows`` (their
    state, coefficients and faults written already, ``steps`` zero)."""
    for i in rows:
        noise = _reading_noise(key[i], steps[i], cfg, icfg[I_SUBSTEPS])
        _read(i, steps, fs, coef, fint, ffl, cfg, noise)
        if icfg[I_WITH_GPV]:
            _gpv_step(i, fs, gpv_out, gpv_rest, lines, planes, True)
        _observe(i, fs, icfg[I_OBS_MODE], feat_low, feat_high, obs)


@compiled
def env_step(
    actions,
    skip,
    steps,
    key,
    fs,
    coef,
    fint,
    ffl,
    cfg,
    icfg,
    gains,
    gpv_out,
    gpv_state,
    lines,
    planes,
    feat_low,
    feat_high,
    obs,
    reward,
    outcome,
    terminated,
    truncated,
    t_out,
    active,
):
    """One env step of every row not in ``skip``: a declaration (``actions[i] > 0``) is judged
    before the plant moves and ends the episode; ``0`` advances the row one sample (regulator,
    integration, readings, GPV filter) and judges it. Writes every row of ``obs`` (left
    unwritten for skipped rows), ``reward`` (0 for skipped rows), ``outcome`` (``RUNNING``
    while the episode goes on, and for skipped rows), ``terminated``, ``truncated``, and
    each row's time ``t_out`` and whether a fault is ``active`` (for the infos; skipped rows
    too, as they stand). Returns the numbers of rows that ended and of rows skipped."""
    substeps, max_steps = icfg[I_SUBSTEPS], icfg[I_MAX_STEPS]
    ended = skipped = 0
    for i in range(actions.shape[0]):
        if skip[i]:
            t_out[i] = steps[i] * cfg[C_DT]
            active[i] = t_out[i] >= fs[i, S_ONSET]
            outcome[i], reward[i] = RUNNING, 0.0
            terminated[i] = truncated[i] = False
            skipped += 1
            continue
        a = actions[i]
        if a == 0:
            if icfg[I_CLOSED]:
                _regulate(i, fs, gains, cfg[C_DT])
            noise = _reading_noise(key[i], steps[i] + 1, cfg, substeps)
            _integrate(i, steps, key, fs, coef, fint, ffl, cfg, substeps)
            steps[i] += 1
            _read(i, steps, fs, coef, fint, ffl, cfg, noise)
            if icfg[I_WITH_GPV]:
                _gpv_step(i, fs, gpv_out, gpv_state, lines, planes, False)
        _observe(i, fs, icfg[I_OBS_MODE], feat_low, feat_high, obs)
        code, reward[i] = _judge(i, a, steps, fs, cfg, max_steps)
        outcome[i] = code
        # Codes: RUNNING < 0 <= terminal codes <= FALSE_ALARM < truncation codes.
        terminated[i] = code >= 0 and code <= FALSE_ALARM
        truncated[i] = code > FALSE_ALARM
        ended += code != RUNNING
        t_out[i] = steps[i] * cfg[C_DT]
        active[i] = t_out[i] >= fs[i, S_ONSET]
    return ended, skipped


@compiled
def engine_step(u_d, steps, key, fs, coef, fint, ffl, cfg, substeps):
    """Advance every row one sample at commanded actuator outputs ``u_d (n, 3)`` (open loop,
    no judging): the plant alone, for :class:`fdigym.envs.ge21.GE21Engine`."""
    for i in range(u_d.shape[0]):
        for j in range(3):
            fs[i, S_UD + j] = _clip(u_d[i, j])
        noise = _reading_noise(key[i], steps[i] + 1, cfg, substeps)
        _integrate(i, steps, key, fs, coef, fint, ffl, cfg, substeps)
        steps[i] += 1
        _read(i, steps, fs, coef, fint, ffl, cfg, noise)


@compiled
def engine_read(u_d, steps, key, fs, coef, fint, ffl, cfg, substeps):
    """Readings of every row at its current sample for commands ``u_d (n, 3)``."""
    for i in range(u_d.shape[0]):
        for j in range(3):
            fs[i, S_UD + j] = _clip(u_d[i, j])
        _read(i, steps, fs, coef, fint, ffl, cfg, _reading_noise(key[i], steps[i], cfg, substeps))
