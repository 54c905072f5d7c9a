"""Network arithmetic whose results do not depend on the machine.

A planner amplifies the last bit of a network output into a different episode within tens of steps, so an
episode, a sweep cell or a pinned return repeats on another computer only if every number on the way is the
same there to the last bit. What differs between x86-64 machines, and how each is settled here:

- **BLAS** (``x @ w``): OpenBLAS picks a kernel for the CPU (Haswell, SkylakeX, Sandybridge, Prescott, ...) and
  each sums a dot product in its own order, with or without FMA. :func:`quantized_matmul` puts both operands on
  integer grids small enough that every partial sum is an integer below 2**53: float64 represents all of them
  exactly, so any summation order and any FMA give the same exact result. Operands are scaled by powers of two
  (exact), and the float64 rounding happens only after the exact product.
- **numpy's transcendental ufuncs** (``np.tanh``, ``np.exp``, ``np.logaddexp``, ``np.power``): numpy dispatches
  them to SIMD code by CPU (AVX2, AVX-512) and otherwise calls the C library's libm, whose glibc picks FMA or
  non-FMA variants by CPU. :func:`tanh`, :func:`exp`, :func:`softplus` and :func:`powers` here use only
  operations that IEEE 754 rounds exactly the same way on every machine (+, -, *, /, rint, ldexp, frexp,
  comparisons), in a fixed order; numpy never fuses separate ufuncs into FMAs.
- **numpy's sums** (``np.sum``, ``add.reduce``): the same pairwise order in every SIMD build (checked by
  ``tests/test_numerics.py`` with numpy's AVX2 paths turned off).
- **MuJoCo** (the wheel is built for AVX with no run-time dispatch) and the order of ``mujoco.batch``'s threads
  (every simulation is independent): the same on every machine MuJoCo runs on, except for the sin/cos/exp it takes
  from the system's libm: glibc uses FMA variants on CPUs with AVX2 and FMA (Intel since Haswell, AMD since Zen)
  and others on CPUs without (Sandy/Ivy Bridge), and a different glibc may round differently. Nothing in Python
  can change that; docs/results.md ("What reproduces where") says what it means.

The price is a few more numpy calls per layer than one float32 GEMM; ``bench/planner_bench.py --before REV``
measures it against an earlier commit in one run.
"""

from __future__ import annotations

import functools
import math

import numpy as np

# Double-precision significand: integers up to 2**53 are exact in float64.
_SIGNIFICAND_BITS = 53

# 2**f on [-1/2, 1/2] (Chebyshev interpolation, degree 6, in the monomial basis, the constant set to 1 so that
# 2**0 is exact): relative error below 3e-9, a twentieth of float32's resolution (the networks' weights are
# float32). Literal decimals parse to the same doubles everywhere.
_EXP2_COEFFICIENTS = (
    1.0, 0.6931472067028343, 0.24022650922285238, 0.05550327226668047, 0.009618056678956894,
    0.0013400428178172593, 0.00015461444574035835,
)
LOG2E = 1.4426950408889634
# 1.5 * 2**52 + 1023: adding it to |z| < 2**50 rounds z to an integer k and leaves k + 1023 (an exponent
# field) in the sum's low 12 bits.
_ROUNDING_SHIFT = 6755399441055744.0 + 1023.0
_LN2 = 0.6931471805599453
_SQRT_HALF = 0.7071067811865476


def exp2(z: np.ndarray) -> np.ndarray:
    """2**z for float64 ``z`` clipped to [-1022, 1023] (the normal doubles), from a fixed polynomial: a new
    array."""
    z = np.maximum(z, -1022.0, dtype=np.float64)
    return _exp2_in_place(np.minimum(z, 1023.0, out=z))


def _exp2_in_place(z: np.ndarray) -> np.ndarray:
    """2**z for -1022 <= z <= 1023, overwriting z."""
    shifted = z + _ROUNDING_SHIFT  # k + 1023 in the low bits, k = z's nearest integer (half to even, as rint)
    z -= shifted - _ROUNDING_SHIFT  # exact: f = z - k in [-1/2, 1/2]
    p = z * _EXP2_COEFFICIENTS[-1]
    for c in _EXP2_COEFFICIENTS[-2:0:-1]:
        p += c
        p *= z
    p += _EXP2_COEFFICIENTS[0]
    # 2**k: k + 1023 into the exponent field (np.ldexp calls libm per element, 40x slower).
    bits = shifted.view(np.uint64)
    bits <<= np.uint64(52)
    p *= bits.view(np.float64)
    return p


def exp(x: np.ndarray) -> np.ndarray:
    """e**x, float64 (relative error below 3e-9 over the normal doubles)."""
    return exp2(np.multiply(x, LOG2E, dtype=np.float64))


def tanh(x: np.ndarray) -> np.ndarray:
    """tanh(x) = 2 / (1 + 2**(-2x log2 e)) - 1, float64 (absolute error below 1e-8)."""
    s = _exp2_in_place(_clip_exponent(np.multiply(x, -2.0 * LOG2E, dtype=np.float64)))
    s += 1.0
    np.divide(2.0, s, out=s)
    s -= 1.0
    return s


def logistic_grid(z: np.ndarray, bits: int) -> np.ndarray:
    """rint(2**bits / (1 + 2**z)): the logistic of -z ln 2, in [0, 1], on the integer grid of ``bits`` bits that an
    :class:`ExactLinear` with ``logistic_inputs`` takes. Overwrites z.

    An MLP's tanh(y) is 2 sigma(2y) - 1: with z = -2 y log2 e, the next layer takes sigma's grid directly and
    folds the 2u - 1 into its weights and bias, three numpy calls fewer per layer than tanh and a grid."""
    s = _exp2_in_place(_clip_exponent(z))
    s += 1.0
    np.divide(math.ldexp(1.0, bits), s, out=s)
    return np.rint(s, out=s)


def _clip_exponent(z: np.ndarray) -> np.ndarray:
    """z in [-64, 64], in place: 1 + 2**z is 1 or 2**z to double precision beyond."""
    np.maximum(z, -64.0, out=z)
    return np.minimum(z, 64.0, out=z)


def log(x: np.ndarray) -> np.ndarray:
    """The natural logarithm of positive float64 ``x``, from frexp and a fixed atanh series."""
    mantissa, exponent = np.frexp(np.asarray(x, dtype=np.float64))
    small = mantissa < _SQRT_HALF  # keep the mantissa in [sqrt(1/2), sqrt(2)): a short series
    mantissa = np.where(small, mantissa * 2.0, mantissa)
    exponent = exponent - small
    s = (mantissa - 1.0) / (mantissa + 1.0)  # |s| <= 0.172; log m = 2 atanh s
    s2 = s * s
    series = np.full_like(s, 1.0 / 23.0)
    for n in range(21, 0, -2):
        series *= s2
        series += 1.0 / n
    return exponent * _LN2 + 2.0 * s * series


def log1p(x: np.ndarray) -> np.ndarray:
    """log(1 + x) for float64 x > -1, accurate for tiny x too: log(w) x / (w - 1) with w = 1 + x rounded
    (Goldberg's correction), x itself where w rounds to 1."""
    x = np.asarray(x, dtype=np.float64)
    w = 1.0 + x
    ratio = np.divide(x, w - 1.0, out=np.ones_like(x), where=w != 1.0)
    return np.where(w == 1.0, x, log(w) * ratio)


def softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + e**x), stable for large |x|, float64 (what GAIL's reward -log(1 - D) is of the logit)."""
    x = np.asarray(x, dtype=np.float64)
    return np.maximum(x, 0.0) + log1p(exp(-np.abs(x)))


def powers(base: float, count: int) -> np.ndarray:
    """base**0 .. base**(count - 1) by repeated multiplication (no libm ``pow``)."""
    out = np.full(count, float(base))
    if count:
        out[0] = 1.0
    return np.cumprod(out)


def exact_sum_bits(inner: int) -> int:
    """Bits per operand that keep a sum of ``inner`` products of such integers at most 2**53."""
    return (_SIGNIFICAND_BITS - max(int(inner - 1).bit_length(), 0)) // 2


class ExactLinear:
    """``x @ w + b`` with the same bits from every BLAS kernel: one float64 GEMM of integers.

    The weights go on an integer grid of ``bits`` bits below each column's largest entry, and each row of ``x`` on
    one below its own largest entry (:meth:`grid`; a row's result does not depend on the other rows of the batch).
    A sum of ``inner`` such products stays at most 2**53, so the GEMM is exact in any summation order and with or
    without FMA; the only roundings are the scaling back and the bias.

    :param weight: (in, out).
    :param bias: (out,).
    :param output_scale: a factor applied to the result (folded into the column units and the bias).
    :param logistic_inputs: the inputs arrive as :func:`logistic_grid`'s u, standing for x = 2u - 1 (a tanh):
        the weights take the 2 and the bias the -1.
    """

    def __init__(self, weight: np.ndarray, bias: np.ndarray, output_scale: float = 1.0,
                 logistic_inputs: bool = False) -> None:
        weight = np.asarray(weight, dtype=np.float64)
        self.shape: tuple[int, int] = weight.shape
        self.bits = exact_sum_bits(weight.shape[0])
        largest = np.max(np.abs(weight), axis=0, initial=0.0)
        exponent = np.frexp(largest)[1]  # |w| < 2**exponent per column (0 for an all-zero column)
        self.integers = np.rint(np.ldexp(weight, self.bits - exponent))
        unit = np.ldexp(1.0, exponent - self.bits)
        bias = np.asarray(bias, dtype=np.float64)
        if logistic_inputs:
            bias = bias - self.integers.sum(axis=0) * unit  # the integer sums are exact: minus the weights' sum
            unit = unit * math.ldexp(1.0, 1 - self.bits)  # 2 u, u = integer * 2**-bits
        self.unit = unit * output_scale
        self.bias = bias * output_scale

    def grid(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(integers, row units): each row of x as integers of ``bits`` bits times its row's power of two."""
        x = np.asarray(x, dtype=np.float64)
        exponent = np.frexp(np.maximum.reduce(np.abs(x), axis=-1, keepdims=True, initial=0.0))[1]  # |x| < 2**e
        xi = x * np.ldexp(1.0, self.bits - exponent)
        return np.rint(xi, out=xi), np.ldexp(1.0, exponent - self.bits)

    def from_grid(self, xi: np.ndarray, row_units: np.ndarray | None = None) -> np.ndarray:
        """The layer's output for inputs on a grid (``row_units`` None: :func:`logistic_grid`'s)."""
        y = xi @ self.integers
        if row_units is not None:
            y *= row_units
        y *= self.unit
        y += self.bias
        return y

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.from_grid(*self.grid(x))


def platform() -> dict[str, object]:
    """What a result was computed on, for the records that carry one (sweep cells, bundle cards, run metadata, the
    suite's pinned values): with ``portable`` numerics the networks do not depend on it; MuJoCo's calls into the C
    library's libm do on CPUs without AVX2 and FMA, and a native-numerics result depends on all of it."""
    return dict(_platform())


@functools.cache
def cpu_info() -> tuple[str, frozenset[str]]:
    """The CPU's model name and instruction-set flags from /proc/cpuinfo (empty where there is none): which BLAS
    kernels and SIMD paths this machine can be forced into, and what the platform record names."""
    model, flags = "", frozenset()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = frozenset(value.split())
                    break
    except OSError:
        pass
    return model, flags


@functools.cache
def _platform() -> dict[str, object]:
    import platform as stdlib_platform

    import mujoco
    from threadpoolctl import threadpool_info

    cpu, flags = cpu_info()
    cpu = cpu or stdlib_platform.processor() or stdlib_platform.machine()
    blas = next((info for info in threadpool_info() if info.get("user_api") == "blas"), {})
    return {
        "cpu": cpu,
        "cpu_flags": [flag for flag in ("sse4_2", "avx", "avx2", "fma", "avx512f") if flag in flags],
        "blas": f"{blas.get('internal_api', 'none')} {blas.get('version', '')} {blas.get('architecture', '')}".strip(),
        "libc": " ".join(stdlib_platform.libc_ver()),
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "python": stdlib_platform.python_version(),
    }
