"""Compiled reservoir kernels (numba, compiled on first use and cached to disk).

One leaky-integrator step, in place::

    p   = W_in · u + W · x + b            (pre-activation, a scratch vector)
    x  <- (1 − a) · x + a · tanh(p)

``W`` comes in one of two layouts:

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
def _csr_rows(data, indices, indptr, w_in, bias, u, x, pre):  # pragma: no cover - compiled
    n = x.shape[0]
    m = u.shape[0]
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
        s = bias[i]
        for j in range(m):
            s += w_in[i, j] * u[j]
        pre[i] = s + (((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7)))


@njit(cache=True, boundscheck=False, nogil=True, fastmath=True)
def _dense_rows(w, w_in, bias, u, x, pre):  # pragma: no cover - compiled
    n = x.shape[0]
    m = u.shape[0]
    for i in range(n):
        acc = x[0] * 0
        for j in range(n):
            acc += w[i, j] * x[j]
        s = bias[i]
        for j in range(m):
            s += w_in[i, j] * u[j]
        pre[i] = s + acc


@njit(cache=True, boundscheck=False, nogil=True)
def _leak(x, pre, leak_rate):  # pragma: no cover - compiled
    keep = 1 - leak_rate
    for i in range(x.shape[0]):
        x[i] = keep * x[i] + leak_rate * np.tanh(pre[i])


@njit(cache=True, boundscheck=False, nogil=True)
def step_csr(data, indices, indptr, w_in, bias, leak_rate, u, x, pre):  # pragma: no cover
    """One step in place on ``x`` (CSR ``W``); ``pre`` is an n-vector of scratch."""
    _csr_rows(data, indices, indptr, w_in, bias, u, x, pre)
    _leak(x, pre, leak_rate)


@njit(cache=True, boundscheck=False, nogil=True)
def step_dense(w, w_in, bias, leak_rate, u, x, pre):  # pragma: no cover - compiled
    """One step in place on ``x`` (dense ``W``)."""
    _dense_rows(w, w_in, bias, u, x, pre)
    _leak(x, pre, leak_rate)


@njit(cache=True, boundscheck=False, nogil=True)
def run_csr(data, indices, indptr, w_in, bias, leak_rate, U, x, pre, out):  # pragma: no cover
    """Run T steps from state ``x`` (updated in place); row t of ``out`` is x_t."""
    for t in range(U.shape[0]):
        _csr_rows(data, indices, indptr, w_in, bias, U[t], x, pre)
        _leak(x, pre, leak_rate)
        out[t, :] = x


@njit(cache=True, boundscheck=False, nogil=True)
def run_dense(w, w_in, bias, leak_rate, U, x, pre, out):  # pragma: no cover - compiled
    """Run T steps from state ``x`` (updated in place); row t of ``out`` is x_t."""
    for t in range(U.shape[0]):
        _dense_rows(w, w_in, bias, U[t], x, pre)
        _leak(x, pre, leak_rate)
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
