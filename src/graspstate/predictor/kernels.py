"""Compiled reservoir kernels (numba, compiled on first use and cached to disk).

One leaky-integrator step, in place::

    r   = W · x                            (recurrent drive, a scratch vector)
    x  <- (1 − a) · x + a · tanh(r + W_in · u + b)

float64 uses libm's tanh (exact); float32 a vectorisable rational tanh (``fast=True``,
|error| ≤ 3.5e-7). ``W`` comes in one of three layouts (the third, ``perm``, is the
AVX-512 kernel of :mod:`graspstate.predictor.simd`):

- ``csr``: row-compressed sparse (values in the compute dtype, int32 column indices);
  each row is a dot product over its ~n·c non-zeros, with eight independent accumulators
  so the loop is bound by loads rather than by the latency of one floating-point add;
- ``dense``: row-major dense, a contiguous dot product per row that vectorises (SIMD).

The kernels are plain loops over NumPy arrays; nothing here allocates per step except
:func:`run_csr` / :func:`run_dense`, which fill a preallocated (T, n) output.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, boundscheck=False, nogil=True)
def _csr_rows(data, indices, indptr, x, rec):  # pragma: no cover - compiled
    n = x.shape[0]
    zero = x[0] * 0  # a zero of the compute dtype
    for i in range(n):
        a0 = zero
        a1 = zero
        a2 = zero
        a3 = zero
        a4 = zero
        a5 = zero
        a6 = zero
        a7 = zero
        k = indptr[i]
        e = indptr[i + 1]
        while k + 8 <= e:
            a0 += data[k] * x[indices[k]]
            a1 += data[k + 1] * x[indices[k + 1]]
            a2 += data[k + 2] * x[indices[k + 2]]
            a3 += data[k + 3] * x[indices[k + 3]]
            a4 += data[k + 4] * x[indices[k + 4]]
            a5 += data[k + 5] * x[indices[k + 5]]
            a6 += data[k + 6] * x[indices[k + 6]]
            a7 += data[k + 7] * x[indices[k + 7]]
            k += 8
        while k < e:
            a0 += data[k] * x[indices[k]]
            k += 1
        rec[i] = ((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7))


@njit(cache=True, boundscheck=False, nogil=True, fastmath=True)
def _dense_rows(w, x, rec):  # pragma: no cover - compiled
    n = x.shape[0]
    for i in range(n):
        acc = x[0] * 0
        for j in range(n):
            acc += w[i, j] * x[j]
        rec[i] = acc


@njit(cache=True, boundscheck=False, nogil=True)
def drive_leak_exact(w_in_t, bias, leak_rate, u, x, rec):  # pragma: no cover - compiled
    """``x <- (1−a)x + a·tanh(rec + W_in u + b)`` with libm tanh (W_in transposed, (m, n))."""
    keep = 1 - leak_rate
    m = w_in_t.shape[0]
    for i in range(x.shape[0]):
        s = bias[i]
        for j in range(m):
            s += w_in_t[j, i] * u[j]
        x[i] = keep * x[i] + leak_rate * np.tanh(rec[i] + s)


@njit(cache=True, boundscheck=False, nogil=True)
def _drive(w_in_t, bias, leak_rate, u, x, rec, fast):  # pragma: no cover - compiled
    if fast:
        drive_leak_fast32(w_in_t, bias, leak_rate, u, x, rec)
    else:
        drive_leak_exact(w_in_t, bias, leak_rate, u, x, rec)


@njit(cache=True, boundscheck=False, nogil=True)
def step_csr(data, indices, indptr, w_in_t, bias, leak_rate, u, x, rec, fast):
    """One step in place on ``x`` (CSR ``W``); ``rec`` is an n-vector of scratch."""
    # pragma: no cover - compiled
    _csr_rows(data, indices, indptr, x, rec)
    _drive(w_in_t, bias, leak_rate, u, x, rec, fast)


@njit(cache=True, boundscheck=False, nogil=True)
def step_dense(w, w_in_t, bias, leak_rate, u, x, rec, fast):  # pragma: no cover - compiled
    """One step in place on ``x`` (dense ``W``)."""
    _dense_rows(w, x, rec)
    _drive(w_in_t, bias, leak_rate, u, x, rec, fast)


@njit(cache=True, boundscheck=False, nogil=True)
def run_csr(data, indices, indptr, w_in_t, bias, leak_rate, U, x, rec, out, fast):
    """Run T steps from state ``x`` (updated in place); row t of ``out`` is x_t."""
    # pragma: no cover - compiled
    for t in range(U.shape[0]):
        _csr_rows(data, indices, indptr, x, rec)
        _drive(w_in_t, bias, leak_rate, U[t], x, rec, fast)
        out[t, :] = x


@njit(cache=True, boundscheck=False, nogil=True)
def run_dense(w, w_in_t, bias, leak_rate, U, x, rec, out, fast):  # pragma: no cover
    """Run T steps from state ``x`` (updated in place); row t of ``out`` is x_t."""
    for t in range(U.shape[0]):
        _dense_rows(w, x, rec)
        _drive(w_in_t, bias, leak_rate, U[t], x, rec, fast)
        out[t, :] = x


@njit(cache=True, boundscheck=False, nogil=True)
def readout(coef, intercept, x, out):  # pragma: no cover - compiled
    """``out = coefᵀ · x + intercept`` for a (n, m) readout."""
    for j in range(out.shape[0]):
        out[j] = intercept[j]
    for i in range(x.shape[0]):
        xi = x[i]
        for j in range(out.shape[0]):
            out[j] += coef[i, j] * xi


def as_compute(array: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """A C-contiguous copy (or view) of ``array`` in the compute dtype."""
    return np.ascontiguousarray(array, dtype=dtype)


# Rational approximation of tanh for the float32 path (Eigen's ``generic_fast_tanh_float``):
# tanh(s) ≈ s·P(s²)/Q(s²) on s clamped to ±7.9053, |error| ≤ 3.5e-7 against float64 tanh
# (measured on a 2·10⁶-point grid over [−12, 12]). Unlike libm's tanhf it vectorises.
_TANH_CLAMP = 7.90531110763549805
_TANH_P = (-2.76076847742355e-16, 2.00018790482477e-13, -8.60467152213735e-11,
           5.12229709037114e-08, 1.48572235717979e-05, 6.37261928875436e-04,
           4.89352455891786e-03)
_TANH_Q = (1.19825839466702e-06, 1.18534705686654e-04, 2.26843463243900e-03,
           4.89352518554385e-03)


@njit(cache=True, boundscheck=False, nogil=True, fastmath=True, inline="always")
def fast_tanh32(s):  # pragma: no cover - compiled
    c = np.float32(_TANH_CLAMP)
    s = min(max(s, -c), c)
    s2 = s * s
    p = np.float32(_TANH_P[0])
    p = p * s2 + np.float32(_TANH_P[1])
    p = p * s2 + np.float32(_TANH_P[2])
    p = p * s2 + np.float32(_TANH_P[3])
    p = p * s2 + np.float32(_TANH_P[4])
    p = p * s2 + np.float32(_TANH_P[5])
    p = p * s2 + np.float32(_TANH_P[6])
    q = np.float32(_TANH_Q[0])
    q = q * s2 + np.float32(_TANH_Q[1])
    q = q * s2 + np.float32(_TANH_Q[2])
    q = q * s2 + np.float32(_TANH_Q[3])
    return s * p / q


@njit(cache=True, boundscheck=False, nogil=True, fastmath=True)
def drive_leak_fast32(w_in_t, bias, leak_rate, u, x, rec):  # pragma: no cover - compiled
    """float32: ``x <- (1−a)x + a·tanh(rec + W_in u + b)`` with W_in given transposed (3, n)."""
    keep = np.float32(1) - leak_rate
    u0 = u[0]
    u1 = u[1]
    u2 = u[2]
    w0 = w_in_t[0]
    w1 = w_in_t[1]
    w2 = w_in_t[2]
    for i in range(x.shape[0]):
        s = rec[i] + bias[i] + w0[i] * u0 + w1[i] * u1 + w2[i] * u2
        x[i] = keep * x[i] + leak_rate * fast_tanh32(s)
