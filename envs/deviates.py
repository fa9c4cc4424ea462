"""Counter-based normal deviates of the engine kernel.

Noise is counter based: the normal deviates of pair ``c`` in sample block ``k`` of an episode
with noise key ``key`` are a pure function of ``(key, k, c)`` (SplitMix64 of the counter, each
32-bit half of the hash through the 128-layer ziggurat of Marsaglia and Tsang). An episode's
noise therefore does not depend on the batch it runs in, on the other rows or on what they
declare, and no noise is stored ahead. Block ``k`` holds the noise of the readings taken at
sample ``k`` (block 0: the readings at reset) and of the integration that leads to them; the
pairs of a block are listed at :data:`fdigym.envs.kernel.PAIR_SENSOR`.
"""

from __future__ import annotations

import math

import numpy as np

from fdigym._jit import compiled

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_REDRAW_LOW, _REDRAW_HIGH = np.uint64(0xD1B54A32D192ED03), np.uint64(0x8CB92BA72F3D8DD7)
_S7, _S8, _S11, _S27, _S30, _S31, _S32 = (np.uint64(s) for s in (7, 8, 11, 27, 30, 31, 32))
_ONE = np.uint64(1)
_LAYER, _WORD = np.uint64(0x7F), np.uint64(0xFFFFFFFF)
_TO_UNIT = 2.0**-53
#: Base of the ziggurat's 128 layers (Marsaglia and Tsang, 2000).
_R = 3.442619855899
_INV_R = 1.0 / _R


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marsaglia and Tsang's 128-layer ziggurat for the standard normal, for 24-bit uniforms."""
    r, v, scale = _R, 9.91256303526217e-3, 2.0**24
    ki = np.zeros(128, dtype=np.uint64)
    wi, fi = np.zeros(128), np.zeros(128)
    f = math.exp(-0.5 * r * r)
    q = v / f
    ki[0] = np.uint64((r / q) * scale)
    wi[0], wi[127] = q / scale, r / scale
    fi[0], fi[127] = 1.0, f
    dn = tn = r
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(v / dn + math.exp(-0.5 * dn * dn)))
        ki[i + 1] = np.uint64((dn / tn) * scale)
        tn = dn
        fi[i] = math.exp(-0.5 * dn * dn)
        wi[i] = dn / scale
    return ki, wi, fi


_KI, _WI, _FI = _ziggurat_tables()


@compiled(inline="always")
def _mix(z):
    """The SplitMix64 finalizer (a bijection of 64-bit words)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@compiled(inline="always")
def _unit(bits):
    return float(bits >> _S11) * _TO_UNIT


@compiled
def _ziggurat_slow(word, chain):
    """The ~2 % of 32-bit words the ziggurat's fast test rejects: the wedge and tail tests,
    with further words and uniforms from the 64-bit ``chain``."""
    while True:
        idx = int(word & _LAYER)
        negative = ((word >> _S7) & _ONE) == _ONE
        rabs = word >> _S8
        x = float(rabs) * _WI[idx]
        if rabs < _KI[idx]:
            return -x if negative else x
        chain = _mix(chain + _GOLDEN)
        if idx == 0:  # the tail beyond r
            while True:
                xx = -_INV_R * math.log1p(-_unit(chain))
                chain = _mix(chain + _GOLDEN)
                yy = -math.log1p(-_unit(chain))
                chain = _mix(chain + _GOLDEN)
                if yy + yy > xx * xx:
                    return -(_R + xx) if negative else _R + xx
        if (_FI[idx - 1] - _FI[idx]) * _unit(chain) + _FI[idx] < math.exp(-0.5 * x * x):
            return -x if negative else x
        chain = _mix(chain + _GOLDEN)
        word = chain & _WORD


@compiled(inline="always")
def _half(word, chain):
    idx = int(word & _LAYER)
    rabs = word >> _S8
    if rabs < _KI[idx]:
        # The sign bit by arithmetic, not a branch: it is a coin flip, unpredictable.
        sign = 1.0 - 2.0 * float((word >> _S7) & _ONE)
        return sign * (float(rabs) * _WI[idx])
    return _ziggurat_slow(word, chain)


@compiled(inline="always")
def normal_pair(key, counter):
    """Two standard normal deviates, the pair number ``counter`` of the stream ``key`` (both
    uint64): SplitMix64 of the counter, each 32-bit half through the ziggurat (24-bit
    uniforms, ample for noise observed in float32)."""
    bits = _mix(key + (counter + _ONE) * _GOLDEN)
    return (_half(bits & _WORD, bits ^ _REDRAW_LOW), _half(bits >> _S32, bits ^ _REDRAW_HIGH))


@compiled(allocates=True)
def normals(key, start, count):
    """``2 count`` consecutive deviates of stream ``key`` from pair ``start`` (for tests)."""
    out = np.empty(2 * count)
    for k in range(count):
        out[2 * k], out[2 * k + 1] = normal_pair(key, np.uint64(start + k))
    return out
