"""The echo state network of the GSP (paper §III-C, Jaeger 2001): a fixed random reservoir.

State update (leaky integrator, state 0 at the start of every sequence)::

    x_t = (1 − a) · x_{t−1} + a · tanh(W_in · u_t + W · x_{t−1} + b),   x_{−1} = 0

with ``a`` the leak rate, ``u_t`` ∈ R³ the sensor vector and ``x_t`` ∈ Rⁿ.

Initialisation, from ``numpy.random.SeedSequence(seed).spawn(3)`` (one child generator for
W, one for W_in, one for b, so changing one never moves the others):

- ``W`` (n×n, sparse): exactly ``round(c·n²)`` non-zeros at uniformly random positions
  (drawn in O(nnz) by geometric gaps, :func:`random_positions`), values N(0, 1), then
  rescaled so that its spectral radius ρ(W) = max |λ_i(W)| equals ``spectral_radius``
  (see :func:`spectral_radius` for how ρ is computed; the unscaled W and its ρ are memoised
  per (n, c, seed)).
- ``W_in`` (n×3): Bernoulli ±1 entries times ``input_scaling`` (ReservoirPy's default
  input initialiser), with ``input_connectivity`` the fraction of non-zero entries.
- ``b`` (n,): Bernoulli ±1 times ``bias_scaling`` (ReservoirPy 0.3's default input bias).

The connectivity ``c`` depends on how "Sparsity of connections 0.816" (paper Table II) is
read, chosen explicitly with ``sparsity_meaning``:

- ``"fraction_zero"`` (default, the literal reading): 81.6 % of W is zero, ``c = 1 − 0.816``;
- ``"connectivity"``: the paper's value is ReservoirPy's ``rc_connectivity`` renamed,
  ``c = 0.816``.

Precision: ``dtype=np.float64`` computes states equal to ReservoirPy's to 1e-9 given the same
matrices (CSR kernel, libm tanh); ``dtype=np.float32`` keeps the float64 matrices as the
reference (``W_`` etc. are always float64) and runs in single precision (states within 1e-5
of float64) on the AVX-512 ``perm`` layout of :mod:`graspstate.predictor.simd` where the CPU
has it, else on a dense layout. ``docs/performance.md`` has the figures.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, Literal

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numba import njit
from scipy.sparse.linalg import ArpackNoConvergence, eigs

from graspstate.features import N_FEATURES
from graspstate.predictor import kernels, simd

SparsityMeaning = Literal["fraction_zero", "connectivity"]
SPARSITY_MEANINGS: tuple[str, str] = ("fraction_zero", "connectivity")
LAYOUTS = ("auto", "csr", "dense", "perm")
SR_TOL = 1e-9
# Names how W is drawn from the seed (positions by geometric gaps, then N(0, 1) values): a
# tuning study records it, so a study scored with another draw is not silently resumed.
W_DRAW = "geometric-gaps/1"


def connectivity_from_sparsity(sparsity: float, meaning: str) -> float:
    """Fraction of non-zero entries of W for a "sparsity" value read as ``meaning``."""
    if meaning == "fraction_zero":
        return 1.0 - float(sparsity)
    if meaning == "connectivity":
        return float(sparsity)
    raise ValueError(f"sparsity_meaning must be one of {SPARSITY_MEANINGS}, got {meaning!r}")


def spectral_radius(w: sp.spmatrix | sp.sparray | np.ndarray, tol: float = SR_TOL,
                    layout: simd.PermLayout | None = None) -> float:
    """ρ(W) = max_i |λ_i(W)|.

    On AVX-512 hosts: ρ(W⁴)^(1/4) from 16 power steps and 60 Arnoldi steps on W⁴ with the
    float32 perm mat-vec (:func:`graspstate.predictor.simd.spectral_radius_perm`, relative
    error ≤ 2.4e-6 measured on 96 reservoirs with n = 628, about 3 ms, several times
    cheaper than ARPACK). Elsewhere: ARPACK's largest-magnitude
    eigenvalue to relative tolerance ``tol``, with dense LAPACK as the fallback.
    """
    n = w.shape[0]
    if n <= 64:
        return float(np.max(np.abs(scipy.linalg.eigvals(_dense(w)))))
    if n >= 200 and simd.available():
        return simd.spectral_radius_perm(sp.csr_array(w), layout=layout)
    try:
        vals = eigs(sp.csr_array(w), k=1, which="LM", tol=tol, maxiter=20 * n,
                    v0=np.ones(n), return_eigenvectors=False)
        return float(np.max(np.abs(vals)))
    except ArpackNoConvergence:
        return float(np.max(np.abs(scipy.linalg.eigvals(_dense(w)))))


def unit_reservoir(n: int, connectivity: float, seed_entropy: int) -> tuple[sp.csr_array, float]:
    """W before rescaling and its spectral radius, memoised per (n, c, seed).

    A search that varies only the spectral radius, input scaling, leak or ridge (as Optuna
    does) therefore draws and analyses W once. Treat the returned matrix as read-only.
    """
    w, rho, _ = _unit_reservoir(n, connectivity, seed_entropy)
    return w, rho


@lru_cache(maxsize=8)
def _unit_reservoir(n: int, connectivity: float, seed_entropy: int
                    ) -> tuple[sp.csr_array, float,
                               tuple[simd.PermLayout, np.ndarray] | None]:
    rng = np.random.default_rng(np.random.SeedSequence(seed_entropy).spawn(3)[0])
    w = random_recurrent(n, connectivity, rng)
    perm = simd.build_layout_with_positions(w) if n >= 200 and simd.available() else None
    return w, spectral_radius(w, layout=None if perm is None else perm[0]), perm


unit_reservoir.cache_clear = _unit_reservoir.cache_clear  # type: ignore[attr-defined]


def _dense(w: Any) -> np.ndarray:
    return w.toarray() if sp.issparse(w) else np.asarray(w)


def random_positions(total: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` distinct positions in ``[0, total)``, uniformly at random, sorted (int64).

    O(count) instead of ``rng.choice(total, count, replace=False)`` plus a sort:

    1. a Bernoulli(p) subset of ``[0, total)`` by geometric gaps, ``g = 1 + ⌊E / λ⌋`` with
       E ~ Exp(1) and λ = −ln(1 − p) (so P(g = k) = (1 − p)^{k−1} p), positions = cumsum(g) − 1,
       with p four standard deviations above ``count / total`` so that the subset almost
       always holds K ≥ ``count`` positions (otherwise it is drawn again);
    2. K − ``count`` of them, chosen uniformly without replacement, are dropped.

    Given K, a Bernoulli subset is a uniform K-subset, and a uniform ``count``-subset of it
    is a uniform ``count``-subset of ``[0, total)``: the same law as ``rng.choice``.
    """
    if not 0 <= count <= total:
        raise ValueError(f"count must be in [0, {total}], got {count}")
    if count == total:
        return np.arange(total, dtype=np.int64)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    q = count / total
    p = min(1.0, (count + 4.0 * np.sqrt(total * q * (1.0 - q)) + 8.0) / total)
    if p >= 1.0:
        pos = np.arange(total, dtype=np.int64)
    else:
        inv_rate = -1.0 / np.log1p(-p)
        chunk = int(total * p + 4.0 * np.sqrt(total * p * (1.0 - p))) + 16
        while True:
            parts, last = [], -1
            while last < total:
                part, last = _gap_positions(rng.standard_exponential(chunk), inv_rate, last,
                                            total)
                parts.append(part)
            pos = np.concatenate(parts) if len(parts) > 1 else parts[0]
            if pos.size >= count:
                break
    extra = pos.size - count
    if extra:
        keep = np.ones(pos.size, dtype=bool)
        keep[rng.choice(pos.size, size=extra, replace=False)] = False
        pos = pos[keep]
    return pos


@njit(cache=True, boundscheck=False, nogil=True)
def _gap_positions(e: np.ndarray, inv_rate: float, last: int, total: int
                   ) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """Positions ``last + g_1, last + g_1 + g_2, …`` below ``total`` with gaps
    ``g = 1 + ⌊e·inv_rate⌋``; returns them and the last position reached (≥ ``total`` once
    the range is covered, else the caller draws more exponentials and continues)."""
    out = np.empty(e.size, dtype=np.int64)
    k = 0
    for i in range(e.size):
        last += 1 + np.int64(e[i] * inv_rate)
        if last >= total:
            return out[:k], last
        out[k] = last
        k += 1
    return out[:k], last


@njit(cache=True, boundscheck=False, nogil=True)
def _flat_to_csr(flat: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray
                                                     ]:  # pragma: no cover - compiled
    """CSR row pointer and column indices (int32) of sorted flat positions ``i·n + j``."""
    indptr = np.zeros(n + 1, dtype=np.int32)
    cols = np.empty(flat.size, dtype=np.int32)
    row = 0
    for k in range(flat.size):
        r = flat[k] // n
        while row < r:
            row += 1
            indptr[row] = k
        cols[k] = flat[k] - r * n
    while row < n:
        row += 1
        indptr[row] = flat.size
    return indptr, cols


def random_recurrent(n: int, connectivity: float, rng: np.random.Generator) -> sp.csr_array:
    """W before rescaling: ``round(c·n²)`` N(0,1) values at distinct uniform positions.

    Draws, in this order: the sorted flat positions (:func:`random_positions`), then the
    values. Sorted flat positions are already in CSR order: row i holds those in
    ``[i·n, (i+1)·n)`` (a binary search gives the row pointer), nothing is re-sorted.
    This is the one place W is drawn: the predictor and the tuning objective both call it.
    """
    nnz = round(connectivity * n * n)
    flat = random_positions(n * n, nnz, rng)
    values = rng.standard_normal(nnz)
    indptr, cols = _flat_to_csr(flat, n)
    w = sp.csr_array((values, cols, indptr), shape=(n, n))
    w.has_sorted_indices = True
    return w


def bernoulli(shape: tuple[int, ...], connectivity: float, rng: np.random.Generator
              ) -> np.ndarray:
    """±1 with equal probability, each entry kept with probability ``connectivity``."""
    signs = np.where(rng.random(shape) < 0.5, -1.0, 1.0)
    if connectivity < 1.0:
        signs *= rng.random(shape) < connectivity
    return signs


class EchoStateNetwork:
    """A fixed leaky-integrator reservoir; see the module docstring for the equations.

    Hyperparameters are the constructor's arguments (the paper's values are the defaults);
    the reservoir is built from ``seed`` at construction. Learned/derived state:
    ``W_`` (n×n ``scipy.sparse.csr_array``, float64), ``W_in_`` (n×3), ``bias_`` (n,),
    ``connectivity_`` (fraction of non-zeros in W) and ``layout_`` (the compute layout).
    """

    def __init__(self, n_units: int = 628, input_scaling: float = 0.671,
                 spectral_radius: float = 0.366, sparsity: float = 0.816,
                 leak_rate: float = 0.808, seed: int = 0,
                 sparsity_meaning: SparsityMeaning = "fraction_zero",
                 dtype: Any = np.float64, *, n_inputs: int = N_FEATURES,
                 bias_scaling: float = 1.0, input_connectivity: float = 1.0,
                 layout: str = "auto") -> None:
        self.n_units = n_units
        self.input_scaling = input_scaling
        self.spectral_radius = spectral_radius
        self.sparsity = sparsity
        self.leak_rate = leak_rate
        self.seed = seed
        self.sparsity_meaning = sparsity_meaning
        self.dtype = dtype
        self.n_inputs = n_inputs
        self.bias_scaling = bias_scaling
        self.input_connectivity = input_connectivity
        self.layout = layout
        self.initialize()

    # ---------------------------------------------------------------- building
    def initialize(self) -> EchoStateNetwork:
        """Draw W, W_in and b from ``seed`` (see the module docstring)."""
        _check_hyperparameters(self)
        c = connectivity_from_sparsity(self.sparsity, self.sparsity_meaning)
        if not 0.0 < c <= 1.0:
            raise ValueError(f"connectivity of W must be in (0, 1], got {c}")
        too_large = reservoir_too_large(int(self.n_units), float(c))
        if too_large is not None:
            raise ValueError(f"n_units={self.n_units}: {too_large}")
        _, rng_in, rng_b = (np.random.default_rng(s) for s in
                            np.random.SeedSequence(self.seed).spawn(3))
        w0, rho, unit_perm = _unit_reservoir(int(self.n_units), float(c), int(self.seed))
        scale = self.spectral_radius / rho if rho > 0 else 1.0
        w = w0 * scale
        # the perm layout of W is the unit one's slot pattern filled with W's float64 values
        # (rounded once: what a reservoir loaded from the saved W builds)
        self._scaled_layout = unit_perm
        w_in = self.input_scaling * bernoulli((self.n_units, self.n_inputs),
                                              self.input_connectivity, rng_in)
        bias = self.bias_scaling * bernoulli((self.n_units,), 1.0, rng_b)
        self.connectivity_ = c
        return self._set_matrices(w, w_in, bias)

    @classmethod
    def from_matrices(cls, W: Any, W_in: np.ndarray, bias: np.ndarray, leak_rate: float,
                      dtype: Any = np.float64, layout: str = "auto",
                      **hyperparameters: Any) -> EchoStateNetwork:
        """An ESN with given matrices (for loading a saved model or comparing libraries)."""
        esn = cls.__new__(cls)
        n = W.shape[0]
        defaults = {"n_units": n, "input_scaling": float("nan"),
                    "spectral_radius": float("nan"), "sparsity": float("nan"),
                    "seed": -1, "sparsity_meaning": "fraction_zero",
                    "n_inputs": np.asarray(W_in).shape[1], "bias_scaling": float("nan"),
                    "input_connectivity": float("nan")}
        defaults.update(hyperparameters)
        for key, value in defaults.items():
            setattr(esn, key, value)
        esn.leak_rate = float(leak_rate)
        esn.dtype = dtype
        esn.layout = layout
        w = sp.csr_array(W, dtype=np.float64)
        w.sort_indices()
        esn.connectivity_ = w.nnz / float(n * n)
        return esn._set_matrices(w, np.asarray(W_in, dtype=np.float64),
                                 np.asarray(bias, dtype=np.float64).reshape(n))

    def _set_matrices(self, w: sp.csr_array, w_in: np.ndarray, bias: np.ndarray
                      ) -> EchoStateNetwork:
        n = w.shape[0]
        if w.shape != (n, n) or w_in.shape[0] != n or bias.shape != (n,):
            raise ValueError(f"inconsistent shapes W {w.shape}, W_in {w_in.shape}, "
                             f"b {bias.shape}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        dt = np.dtype(self.dtype)
        if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"dtype must be float32 or float64, got {dt}")
        self.W_ = sp.csr_array(w, dtype=np.float64)
        self.W_in_ = np.ascontiguousarray(w_in, dtype=np.float64)
        self.bias_ = np.ascontiguousarray(bias, dtype=np.float64)
        self.layout_ = self._choose_layout(dt)
        self._dt = dt
        self._fast = dt == np.dtype(np.float32)
        self._leak_c = dt.type(self.leak_rate)
        self._w_in_t = kernels.as_compute(self.W_in_.T, dt)
        self._bias_c = kernels.as_compute(self.bias_, dt)
        w_c = sp.csr_array(self.W_, dtype=dt)
        self._w_sparse_c = w_c
        self._csr = (kernels.as_compute(w_c.data, dt),
                     np.ascontiguousarray(w_c.indices, dtype=np.int32),
                     np.ascontiguousarray(w_c.indptr, dtype=np.int32))
        self._w_dense_c = (kernels.as_compute(self.W_.toarray(), dt)
                           if self.layout_ == "dense" else None)
        scaled = getattr(self, "_scaled_layout", None)
        self._scaled_layout = None
        self._perm = None
        if self.layout_ == "perm":
            self._perm = (simd.refill_layout(scaled[0], scaled[1], self.W_.data)
                          if scaled is not None and scaled[0].n == self.W_.shape[0]
                          and scaled[1].size == self.W_.nnz else simd.build_layout(self.W_))
        if self._perm is not None:
            self._xpad = np.zeros(self._perm.padded_x, dtype=np.float32)
            self._rec_pad = np.zeros(self._perm.padded_out, dtype=np.float32)
        return self

    def _choose_layout(self, dt: np.dtype) -> str:
        is32 = dt == np.dtype(np.float32)
        if self.layout == "perm" and not (is32 and simd.available()):
            raise ValueError("layout 'perm' needs dtype float32 and a CPU with AVX-512F")
        if self.layout != "auto":
            return self.layout
        if is32:
            return "perm" if simd.available() else "dense"
        return "csr"

    # ----------------------------------------------------------------- running
    @property
    def n_units_(self) -> int:
        return int(self.W_.shape[0])

    @property
    def compute_dtype(self) -> np.dtype:
        return self._dt

    def zero_state(self) -> np.ndarray:
        """x_{−1} = 0 in the compute dtype."""
        return np.zeros(self.n_units_, dtype=self._dt)

    def step(self, u: np.ndarray, x: np.ndarray, scratch: np.ndarray | None = None
             ) -> np.ndarray:
        """One update of ``x`` **in place** (compute dtype, C-contiguous); returns ``x``.

        ``scratch`` (an n-vector) avoids an allocation; the ``perm`` layout uses buffers of
        the ESN's own (so one ESN must not be stepped from two threads at once; :meth:`run`
        and :meth:`run_batch` allocate theirs, and may run beside a step in another thread).
        """
        u_c = u if (u.dtype == self._dt and u.flags.c_contiguous) else \
            np.ascontiguousarray(u, dtype=self._dt)
        if u_c.shape != (self.n_inputs,):
            u_c = u_c.reshape(self.n_inputs)
        if self._perm is not None:
            p = self._perm
            step, _ = simd.perm_kernels()
            step(p.vals, p.idx, p.tile_ptr, p.n_slices, p.n_blocks, self._w_in_t,
                 self._bias_c, self._leak_c, u_c, x, self._xpad, self._rec_pad)
            return x
        rec = scratch if scratch is not None else np.empty_like(x)
        if self.layout_ == "dense":
            kernels.step_dense(self._w_dense_c, self._w_in_t, self._bias_c, self._leak_c,
                               u_c, x, rec, self._fast)
        else:
            d, i, p_ = self._csr
            kernels.step_csr(d, i, p_, self._w_in_t, self._bias_c, self._leak_c, u_c, x, rec,
                             self._fast)
        return x

    def run(self, U: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """States (T, n) for inputs U (T, 3), from x_{−1} = ``x0`` (default 0)."""
        U_c = self._inputs(U)
        x = self.zero_state() if x0 is None else np.array(x0, dtype=self._dt)
        out = np.empty((U_c.shape[0], self.n_units_), dtype=self._dt)
        if self._perm is not None:
            p = self._perm
            _, run = simd.perm_kernels()
            # buffers of its own (not step's): a predict or partial_fit in one thread must not
            # disturb a control loop stepping in another
            run(p.vals, p.idx, p.tile_ptr, p.n_slices, p.n_blocks, self._w_in_t, self._bias_c,
                self._leak_c, U_c, x, np.zeros(p.padded_x, dtype=np.float32),
                np.zeros(p.padded_out, dtype=np.float32), out)
            return out
        rec = np.empty_like(x)
        if self.layout_ == "dense":
            kernels.run_dense(self._w_dense_c, self._w_in_t, self._bias_c, self._leak_c,
                              U_c, x, rec, out, self._fast)
        else:
            d, i, p_ = self._csr
            kernels.run_csr(d, i, p_, self._w_in_t, self._bias_c, self._leak_c, U_c, x, rec,
                            out, self._fast)
        return out

    def run_pair(self, U: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(run(U), run(V))``, bit for bit, each from x = 0.

        With the float32 perm layout and equal lengths both sequences go through the
        reservoir together: one pass over W's slots per step serves both state vectors
        (:func:`graspstate.predictor.simd.perm_pair_run`), which is what training on a trial
        and its finger mirror needs. Otherwise this is two :meth:`run` calls.
        """
        U_c, V_c = self._inputs(U), self._inputs(V)
        if self._perm is None or U_c.shape[0] != V_c.shape[0]:
            return self.run(U_c), self.run(V_c)
        p = self._perm
        run2 = simd.perm_pair_run()
        x, y = self.zero_state(), self.zero_state()
        out = np.empty((U_c.shape[0], self.n_units_), dtype=self._dt)
        outy = np.empty_like(out)
        run2(p.vals, p.idx, p.tile_ptr, p.n_slices, p.n_blocks, self._w_in_t, self._bias_c,
             self._leak_c, U_c, V_c, x, y, np.zeros(p.padded_x, dtype=np.float32),
             np.zeros(p.padded_x, dtype=np.float32), np.zeros(p.padded_out, dtype=np.float32),
             np.zeros(p.padded_out, dtype=np.float32), out, outy)
        return out, outy

    def warmup(self) -> EchoStateNetwork:
        """Compile the step and run kernels now (the perm kernels are compiled on first use,
        ~0.5 s, and cannot be cached to disk), so a control loop's first step is not slow."""
        x = self.zero_state()
        self.step(np.zeros(self.n_inputs, dtype=self._dt), x, np.empty_like(x))
        self.run(np.zeros((1, self.n_inputs)))
        return self

    def run_batch(self, U: np.ndarray) -> np.ndarray:
        """States (B, T, n) for B equal-length sequences U (B, T, 3), each from x = 0.

        One matrix–matrix product per step: ``X_t = (1−a)X_{t−1} + a·tanh(U_t W_inᵀ +
        X_{t−1} Wᵀ + 1bᵀ)`` with X (B, n).
        """
        U_c = np.asarray(U, dtype=self._dt)
        if U_c.ndim != 3 or U_c.shape[2] != self.n_inputs:
            raise ValueError(f"U must have shape (B, T, {self.n_inputs}), got {U_c.shape}")
        b, t_len, _ = U_c.shape
        out = np.empty((b, t_len, self.n_units_), dtype=self._dt)
        x = np.zeros((b, self.n_units_), dtype=self._dt)
        a = self._leak_c
        drive = U_c @ self._w_in_t + self._bias_c  # (B, T, n)
        wt_dense = self._w_dense_c.T if self._w_dense_c is not None else None
        for t in range(t_len):
            rec = x @ wt_dense if wt_dense is not None else (self._w_sparse_c @ x.T).T
            x = (1 - a) * x + a * np.tanh(drive[:, t, :] + rec)
            out[:, t, :] = x
        return out

    def _inputs(self, U: np.ndarray) -> np.ndarray:
        U_c = np.ascontiguousarray(U, dtype=self._dt)
        if U_c.ndim != 2 or U_c.shape[1] != self.n_inputs:
            raise ValueError(f"U must have shape (T, {self.n_inputs}), got {U_c.shape}")
        return U_c

    def hyperparameters(self) -> dict[str, Any]:
        return {"n_units": int(self.n_units), "input_scaling": float(self.input_scaling),
                "spectral_radius": float(self.spectral_radius),
                "sparsity": float(self.sparsity), "sparsity_meaning": self.sparsity_meaning,
                "leak_rate": float(self.leak_rate), "seed": int(self.seed),
                "bias_scaling": float(self.bias_scaling),
                "input_connectivity": float(self.input_connectivity)}


# Memory a built reservoir holds per non-zero of W (its float64 CSR arrays, the float32
# compute layout and the build's own arrays): 51-69 B measured with tracemalloc for 3000 and
# 6000 units at the paper's connectivity.
BYTES_PER_NONZERO = 64


def reservoir_bytes(n_units: int, connectivity: float) -> int:
    """About how much memory a reservoir of ``n_units`` at ``connectivity`` needs (bytes)."""
    return int(BYTES_PER_NONZERO * connectivity * float(n_units) ** 2)


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of /proc/meminfo (bytes), or None where there is none."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def reservoir_too_large(n_units: int, connectivity: float) -> str | None:
    """Why a reservoir of this size cannot be built on this machine, or None if it fits.

    Without this check a mistyped ``n_units`` (100000 for 1000) spent minutes filling all
    memory before the system killed the process.
    """
    need, have = reservoir_bytes(n_units, connectivity), available_memory_bytes()
    if have is None or need <= have:
        return None
    return (f"a reservoir of {n_units} units at connectivity {connectivity:.3g} needs about "
            f"{need / 2**30:.1f} GiB, more than the {have / 2**30:.1f} GiB of memory "
            "available")


def _check_hyperparameters(esn: EchoStateNetwork) -> None:
    if int(esn.n_units) != esn.n_units or esn.n_units < 1:
        raise ValueError(f"n_units must be a positive integer, got {esn.n_units!r}")
    if not 0.0 < esn.leak_rate <= 1.0:
        raise ValueError(f"leak_rate must be in (0, 1], got {esn.leak_rate!r}")
    for name in ("spectral_radius", "input_scaling", "bias_scaling"):
        value = getattr(esn, name)
        if not 0.0 <= value < math.inf:  # NaN fails too
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if esn.sparsity_meaning not in SPARSITY_MEANINGS:
        raise ValueError(f"sparsity_meaning must be one of {SPARSITY_MEANINGS}, "
                         f"got {esn.sparsity_meaning!r}")
    if not 0.0 < esn.input_connectivity <= 1.0:
        raise ValueError(f"input_connectivity must be in (0, 1], got {esn.input_connectivity}")
