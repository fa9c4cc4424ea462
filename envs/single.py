"""The single-engine fast path of ``GE21Env``: the per-step work of the batched core
(:class:`fdigym.envs.ge21_env._Episodes` with one row) in plain Python floats.

A NumPy call costs microseconds whatever the array size, and a batched step makes about 150
of them, so a batch of one is slow. This class takes over an episode right after the batched
core has reset it (parameters, faults, trims and first readings come from there) and then
steps the same equations, in the same order. Its noise comes from the same generator, drawn
for the whole episode at once (one call instead of three a step): the same numbers in the same
order as the batched core would draw them, so an episode run to its end leaves the generator
where the batched core would; one that ends with a declaration has drawn ahead. The tests
check that its episodes equal the batched core's.
"""

from __future__ import annotations

import math
from math import acos, sqrt
from operator import mul

import numpy as np

from fdigym.envs import gps_design
from fdigym.envs.ge21 import C_OP9, COMPONENTS, NONLINEAR_INPUT_LIMIT, SIGNAL_RANGE
from fdigym.faults import DEAD_VALUE, parse_faults

_LOW, _HIGH = SIGNAL_RANGE
_L = NONLINEAR_INPUT_LIMIT
C31, C32 = (float(v) for v in C_OP9[2])


def _clip(value: float, low: float = _LOW, high: float = _HIGH) -> float:
    return low if value < low else high if value > high else value


def _pade(u: float) -> float:
    """The scalar of :func:`fdigym.envs.ge21.saturate` for ``|u| <= 1`` (actuator outputs are
    saturated there first, so its clip at ``|u / L| = 4.97`` never acts)."""
    z = u * (1.0 / _L)
    z2 = z * z
    numerator = z * (135135.0 + z2 * (17325.0 + z2 * (378.0 + z2)))
    return _L * numerator / (135135.0 + z2 * (62370.0 + z2 * (3150.0 + z2 * 28.0)))


class _ScalarFaults:
    """The faults of one engine on a group of channels, as the batched schedule applies them."""

    def __init__(self, faults, channels):
        index = {name: k for k, name in enumerate(channels)}
        self.items = [(f, index[f.component]) for f in faults if f.component in index]
        self.held = [DEAD_VALUE if f.shape == "dead" else f.value for f, _ in self.items]

    def apply(self, t: float, values: list[float]) -> list[float]:
        if not self.items:
            return values
        out = list(values)
        replacing = []
        for k, (f, channel) in enumerate(self.items):
            tau = t - f.onset
            if tau < 0.0:
                continue
            shape = f.shape
            if shape == "bias":
                out[channel] += f.magnitude
            elif shape == "ramp":
                out[channel] += f.magnitude * min(tau / f.ramp_time, 1.0)
            elif shape == "sine":
                out[channel] += f.magnitude * math.sin(2.0 * math.pi * tau / f.period)
            elif shape == "drift":
                out[channel] += f.rate * tau
            else:
                replacing.append((k, channel))
        for k, channel in replacing:
            if self.held[k] is None:
                self.held[k] = values[channel]
            out[channel] = self.held[k]
        return out


class SingleEngine:
    """One engine's episode stepped in Python floats, taken over from a reset batched core."""

    def __init__(self, core):
        engine, cfg = core.engine, core.config
        self.config = cfg
        self.dt, self.substeps = engine.dt, engine.substeps
        self.c = c = {k: float(v[0]) for k, v in engine.params.columns.items()}
        self.B, self.G2, self.G3 = ([[c[f"{m}{i}{k}"] for k in range(3)] for i in range(2)]
                                    for m in ("B", "G2", "G3"))  # fmt: skip
        self.E3, self.H2, self.H3 = ([c[f"{m}{k}"] for k in range(3)] for m in ("E3", "H2", "H3"))
        self.x = [float(v) for v in engine.x[0]]
        self.t = float(engine.t[0])
        self.steps = int(core.steps[0])
        self.onset = float(core.onset[0])
        self.fault_mask = [bool(v) for v in core.fault_mask[0]]
        faults = parse_faults(core.faults[0], COMPONENTS)  # in the schedules' slot order
        self.actuator_faults = _ScalarFaults(faults, engine.actuator_faults.channels)
        self.sensor_faults = _ScalarFaults(faults, engine.sensor_faults.channels)
        self.sensor_std = [float(v) for v in engine._sensor_std]
        self.servo_std = [float(v) for v in engine._servo_std]
        self.process_std = [float(v) for v in engine._process_std]
        self.noisy = (any(self.process_std), any(self.sensor_std), any(self.servo_std))
        per_step = 2 * self.substeps * self.noisy[0] + 3 * self.noisy[1] + 3 * self.noisy[2]
        remaining = max(cfg.max_steps - self.steps, 0)
        self._noise = engine.rng.standard_normal(per_step * remaining, dtype=np.float32).tolist()
        self._next = 0
        self.y = [float(v) for v in core.y[0]]
        self.u_reading = [float(v) for v in core.u_reading[0]]
        self.u_d = [float(v) for v in core.u_d[0]]
        self.closed = core.regulator is not None
        if self.closed:
            self.Kx = core.regulator._Kx_T.T.tolist()
            self.Ki = core.regulator._Ki_T.T.tolist()
            self.xi = [float(v) for v in core.regulator.xi[0]]
        self.mode = cfg.obs_mode
        self.gpv = core.gpv
        if self.gpv is not None:
            bank = core.gpv
            self.z = bank.z[0].tolist()
            # Rows over [z; v]: p = [Cd Dd] [z; v], z' = [Ad Bd] [z; v].
            self.output_rows = np.hstack([bank.Cd_T.T, bank.Dd_T.T]).tolist()
            self.state_rows = np.hstack([bank.Ad_T.T, bank.Bd_T.T]).tolist()
            self.features = core.gpv_obs[0].tolist()
            self.unit = gps_design.REFERENCE_LINES.unit.T.tolist()
            self.basis = gps_design.SENSOR_PLANE_SET.basis.T.tolist()
            self.low, self.high = core._gpv_low.tolist(), core._gpv_high.tolist()

    def _draw(self, k: int) -> list[float]:
        start = self._next
        self._next = start + k
        return self._noise[start : start + k]

    # -- the plant ----------------------------------------------------------------------
    def _drive(self, u: list[float], sat: list[float]) -> tuple[float, float]:
        (b0, b1), (g20, g21), (g30, g31) = self.B, self.G2, self.G3
        d0 = b0[0] * u[0] + b0[1] * u[1] + b0[2] * u[2]
        d1 = b1[0] * u[0] + b1[1] * u[1] + b1[2] * u[2]
        for k in range(3):
            v = sat[k]
            v2 = v * v
            v3 = v2 * v
            d0 += g20[k] * v2 + g30[k] * v3
            d1 += g21[k] * v2 + g31[k] * v3
        return d0, d1

    def _ps3(self, x0: float, x1: float, u: list[float], sat: list[float]) -> float:
        e3, h2, h3 = self.E3, self.H2, self.H3
        y = C31 * x0 + C32 * x1 + self.c["ps3_shift"]
        for k in range(3):
            v = sat[k]
            v2 = v * v
            y = y + e3[k] * u[k] + h2[k] * v2 + h3[k] * (v2 * v)
        return y

    def _engine_step(self, u_d: list[float]) -> None:
        u_d = [_LOW if v < _LOW else _HIGH if v > _HIGH else v for v in u_d]
        u = [
            _LOW if v < _LOW else _HIGH if v > _HIGH else v
            for v in self.actuator_faults.apply(self.t, u_d)
        ]
        sat = [_pade(v) for v in u]
        d0, d1 = self._drive(u, sat)
        h = self.dt / self.substeps
        x0, x1 = self.x
        c = self.c
        a00, a01, a10, a11 = c["A00"], c["A01"], c["A10"], c["A11"]
        k0, k1, s0, s1 = c["kappa0"], c["kappa1"], c["x_shift0"], c["x_shift1"]

        def f(x0: float, x1: float) -> tuple[float, float]:
            e0, e1 = x0 - s0, x1 - s1
            return (a00 * e0 + a01 * e1 - k0 * x0 * x0 + d0,
                    a10 * e0 + a11 * e1 - k1 * x1 * x1 + d1)  # fmt: skip

        noisy = self.noisy[0]
        for _ in range(self.substeps):
            a0, a1 = f(x0, x1)
            b0, b1 = f(x0 + 0.5 * h * a0, x1 + 0.5 * h * a1)
            c0, c1 = f(x0 + 0.5 * h * b0, x1 + 0.5 * h * b1)
            e0, e1 = f(x0 + h * c0, x1 + h * c1)
            x0 = x0 + (h / 6.0) * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
            x1 = x1 + (h / 6.0) * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
            if noisy:
                w0, w1 = self._draw(2)
                x0 = x0 + self.process_std[0] * w0
                x1 = x1 + self.process_std[1] * w1
            x0, x1 = _clip(x0), _clip(x1)
        self.x = [x0, x1]
        self.t = self.t + self.dt
        after = [
            _LOW if v < _LOW else _HIGH if v > _HIGH else v
            for v in self.actuator_faults.apply(self.t, u_d)
        ]
        if after != u:  # a time-varying actuator fault moved the output during the step
            u, sat = after, [_pade(v) for v in after]
        y = [x0, x1, self._ps3(x0, x1, u, sat)]
        if self.noisy[1]:
            noise = self._draw(3)
            y = [y[k] + self.sensor_std[k] * noise[k] for k in range(3)]
        self.y = [
            _LOW if v < _LOW else _HIGH if v > _HIGH else v
            for v in self.sensor_faults.apply(self.t, y)
        ]
        reading = u_d
        if self.noisy[2]:
            noise = self._draw(3)
            reading = [u_d[k] + self.servo_std[k] * noise[k] for k in range(3)]
        self.u_reading = [_LOW if v < _LOW else _HIGH if v > _HIGH else v for v in reading]

    # -- one sample of the env -----------------------------------------------------------
    def advance(self) -> None:
        if self.closed:
            y, xi, Kx, Ki = self.y, self.xi, self.Kx, self.Ki
            self.u_d = [_clip(-(Kx[i][0] * y[0] + Kx[i][1] * y[1])
                              - (Ki[i][0] * xi[0] + Ki[i][1] * xi[1] + Ki[i][2] * xi[2]))
                        for i in range(3)]  # fmt: skip
            self.xi = [xi[k] - self.dt * y[k] for k in range(3)]
        self._engine_step(self.u_d)
        self.steps += 1
        if self.gpv is not None:
            w = self.z + self.y + self.u_reading
            p = [sum(map(mul, row, w)) for row in self.output_rows]
            self.z = [sum(map(mul, row, w)) for row in self.state_rows]
            self.features = self._features(p)

    def _features(self, p: list[float]) -> list[float]:
        norm = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        scale = 1.0 / norm if norm > 0.0 else 0.0  # a zero GPV is at pi/2 of everything
        p0, p1, p2 = p
        lines = [acos(min(abs(u0 * p0 + u1 * p1 + u2 * p2) * scale, 1.0))
                 for u0, u1, u2 in self.unit]  # fmt: skip
        c = [b0 * p0 + b1 * p1 + b2 * p2 for b0, b1, b2 in self.basis]
        planes = [acos(min(sqrt(c[0] * c[0] + c[1] * c[1]) * scale, 1.0)),
                  acos(min(sqrt(c[2] * c[2] + c[3] * c[3]) * scale, 1.0))]  # fmt: skip
        return [*p, norm, *lines, *planes]

    def observation(self) -> np.ndarray:
        parts = [] if self.mode == "gpv" else self.y + self.u_reading
        if self.mode != "raw":
            parts = parts + [min(max(v, lo), hi) for v, lo, hi in
                             zip(self.features, self.low, self.high, strict=True)]  # fmt: skip
        return np.array(parts, dtype=np.float32)

    def judge(self, action: int) -> tuple[float, bool, bool, int]:
        """Reward, terminated, truncated and outcome code (-1: running), as ``_Episodes``."""
        cfg = self.config
        t = self.steps * cfg.dt
        active = t >= self.onset
        if action > 0:
            outcome = (0 if self.fault_mask[action - 1] else 1) if active else 2
            values = (cfg.reward_correct, cfg.reward_wrong, cfg.reward_false_alarm)
            return values[outcome], True, False, outcome
        reward = -cfg.step_penalty if active else 0.0
        if self.steps >= cfg.max_steps:
            ever_active = math.isfinite(self.onset) and self.onset <= t
            return (reward + (cfg.reward_missed if ever_active else 0.0), False, True,
                    3 if ever_active else 4)  # fmt: skip
        return reward, False, False, -1
