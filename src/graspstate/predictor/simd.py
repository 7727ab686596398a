"""A gather-free AVX-512 sparse mat-vec for the float32 reservoir (``layout="perm"``).

Why: a row-compressed (CSR) product needs x[col[k]] for every non-zero, i.e. a gather;
scalar gathers cap it at about one non-zero per cycle and the vector gather instruction
is slow on this class of CPU, while a dense float32 product streams all n² weights. This
layout keeps only (about twice) the non-zeros and fetches x from registers instead:

- x is cut into blocks of 32 (two 16-lane registers xa, xb);
- W is cut into tiles of 16 rows × 32 columns; a tile's non-zeros are dealt into "slots",
  one slot holding at most one non-zero per row: 16 float32 values (0 where a row has run
  out) and 16 column offsets 0..31 (uint8);
- per slot, ``vpermi2ps`` picks the 16 needed x values out of (xa, xb) in one
  register-to-register instruction, and one FMA adds value × x into the 16 row sums.

A tile needs as many slots as its fullest row, so the slots hold ~1.7–2× the non-zeros.
The kernel is written in LLVM IR, compiled on first use for the host CPU (llvmlite, which
numba already depends on) and called from numba through a C function pointer. Hosts without
AVX-512 use the dense kernel instead (:func:`available`).
"""

from __future__ import annotations

import ctypes
from functools import cache
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numba import njit

LANES = 16
BLOCK = 32

_IR = """
declare <16 x float> @llvm.x86.avx512.vpermi2var.ps.512(<16 x float>, <16 x i32>, <16 x float>)
declare <16 x float> @llvm.fma.v16f32(<16 x float>, <16 x float>, <16 x float>)

define void @perm_matvec(ptr noalias %vals, ptr noalias %idx, ptr noalias %tptr,
                         ptr noalias %x, ptr noalias %out, i64 %nslices, i64 %nblocks) {
entry:
  br label %slice
slice:
  %s = phi i64 [0, %entry], [%s1, %slice_end]
  br label %block
block:
  %b = phi i64 [0, %slice], [%b1, %block_end]
  %ba0 = phi <16 x float> [zeroinitializer, %slice], [%ea0, %block_end]
  %ba1 = phi <16 x float> [zeroinitializer, %slice], [%ea1, %block_end]
  %ba2 = phi <16 x float> [zeroinitializer, %slice], [%ea2, %block_end]
  %ba3 = phi <16 x float> [zeroinitializer, %slice], [%ea3, %block_end]
  %xo = mul i64 %b, 32
  %xpa = getelementptr float, ptr %x, i64 %xo
  %xa = load <16 x float>, ptr %xpa, align 4
  %xo2 = add i64 %xo, 16
  %xpb = getelementptr float, ptr %x, i64 %xo2
  %xb = load <16 x float>, ptr %xpb, align 4
  %t0 = mul i64 %s, %nblocks
  %t = add i64 %t0, %b
  %tp0 = getelementptr i64, ptr %tptr, i64 %t
  %q0 = load i64, ptr %tp0, align 8
  %t1 = add i64 %t, 1
  %tp1 = getelementptr i64, ptr %tptr, i64 %t1
  %qe = load i64, ptr %tp1, align 8
  %empty = icmp sge i64 %q0, %qe
  br i1 %empty, label %block_end, label %slot
slot:
  %q = phi i64 [%q0, %block], [%q1, %slot]
  %a0 = phi <16 x float> [%ba0, %block], [%new, %slot]
  %a1 = phi <16 x float> [%ba1, %block], [%a0, %slot]
  %a2 = phi <16 x float> [%ba2, %block], [%a1, %slot]
  %a3 = phi <16 x float> [%ba3, %block], [%a2, %slot]
  %vo = mul i64 %q, 16
  %vp = getelementptr float, ptr %vals, i64 %vo
  %v = load <16 x float>, ptr %vp, align 4
  %ip = getelementptr i8, ptr %idx, i64 %vo
  %ib = load <16 x i8>, ptr %ip, align 1
  %ii = zext <16 x i8> %ib to <16 x i32>
  %g = call <16 x float> @llvm.x86.avx512.vpermi2var.ps.512(<16 x float> %xa, <16 x i32> %ii,
                                                              <16 x float> %xb)
  %new = call <16 x float> @llvm.fma.v16f32(<16 x float> %v, <16 x float> %g,
                                            <16 x float> %a3)
  %q1 = add i64 %q, 1
  %more = icmp slt i64 %q1, %qe
  br i1 %more, label %slot, label %block_end
block_end:
  %ea0 = phi <16 x float> [%ba0, %block], [%new, %slot]
  %ea1 = phi <16 x float> [%ba1, %block], [%a0, %slot]
  %ea2 = phi <16 x float> [%ba2, %block], [%a1, %slot]
  %ea3 = phi <16 x float> [%ba3, %block], [%a2, %slot]
  %b1 = add i64 %b, 1
  %bmore = icmp slt i64 %b1, %nblocks
  br i1 %bmore, label %block, label %slice_end
slice_end:
  %s01 = fadd <16 x float> %ea0, %ea1
  %s23 = fadd <16 x float> %ea2, %ea3
  %sum = fadd <16 x float> %s01, %s23
  %oo = mul i64 %s, 16
  %op = getelementptr float, ptr %out, i64 %oo
  store <16 x float> %sum, ptr %op, align 4
  %s1 = add i64 %s, 1
  %smore = icmp slt i64 %s1, %nslices
  br i1 %smore, label %slice, label %done
done:
  ret void
}

define void @perm_matvec2(ptr noalias %vals, ptr noalias %idx, ptr noalias %tptr,
                          ptr noalias %x, ptr noalias %out, ptr noalias %y,
                          ptr noalias %outy, i64 %nslices, i64 %nblocks) {
entry:
  br label %slice
slice:
  %s = phi i64 [0, %entry], [%s1, %slice_end]
  br label %block
block:
  %b = phi i64 [0, %slice], [%b1, %block_end]
  %ba0 = phi <16 x float> [zeroinitializer, %slice], [%ea0, %block_end]
  %ba1 = phi <16 x float> [zeroinitializer, %slice], [%ea1, %block_end]
  %ba2 = phi <16 x float> [zeroinitializer, %slice], [%ea2, %block_end]
  %ba3 = phi <16 x float> [zeroinitializer, %slice], [%ea3, %block_end]
  %bc0 = phi <16 x float> [zeroinitializer, %slice], [%ec0, %block_end]
  %bc1 = phi <16 x float> [zeroinitializer, %slice], [%ec1, %block_end]
  %bc2 = phi <16 x float> [zeroinitializer, %slice], [%ec2, %block_end]
  %bc3 = phi <16 x float> [zeroinitializer, %slice], [%ec3, %block_end]
  %xo = mul i64 %b, 32
  %xpa = getelementptr float, ptr %x, i64 %xo
  %xa = load <16 x float>, ptr %xpa, align 4
  %xo2 = add i64 %xo, 16
  %xpb = getelementptr float, ptr %x, i64 %xo2
  %xb = load <16 x float>, ptr %xpb, align 4
  %ypa = getelementptr float, ptr %y, i64 %xo
  %ya = load <16 x float>, ptr %ypa, align 4
  %ypb = getelementptr float, ptr %y, i64 %xo2
  %yb = load <16 x float>, ptr %ypb, align 4
  %t0 = mul i64 %s, %nblocks
  %t = add i64 %t0, %b
  %tp0 = getelementptr i64, ptr %tptr, i64 %t
  %q0 = load i64, ptr %tp0, align 8
  %t1 = add i64 %t, 1
  %tp1 = getelementptr i64, ptr %tptr, i64 %t1
  %qe = load i64, ptr %tp1, align 8
  %empty = icmp sge i64 %q0, %qe
  br i1 %empty, label %block_end, label %slot
slot:
  %q = phi i64 [%q0, %block], [%q1, %slot]
  %a0 = phi <16 x float> [%ba0, %block], [%new, %slot]
  %a1 = phi <16 x float> [%ba1, %block], [%a0, %slot]
  %a2 = phi <16 x float> [%ba2, %block], [%a1, %slot]
  %a3 = phi <16 x float> [%ba3, %block], [%a2, %slot]
  %c0 = phi <16 x float> [%bc0, %block], [%newc, %slot]
  %c1 = phi <16 x float> [%bc1, %block], [%c0, %slot]
  %c2 = phi <16 x float> [%bc2, %block], [%c1, %slot]
  %c3 = phi <16 x float> [%bc3, %block], [%c2, %slot]
  %vo = mul i64 %q, 16
  %vp = getelementptr float, ptr %vals, i64 %vo
  %v = load <16 x float>, ptr %vp, align 4
  %ip = getelementptr i8, ptr %idx, i64 %vo
  %ib = load <16 x i8>, ptr %ip, align 1
  %ii = zext <16 x i8> %ib to <16 x i32>
  %g = call <16 x float> @llvm.x86.avx512.vpermi2var.ps.512(<16 x float> %xa, <16 x i32> %ii,
                                                              <16 x float> %xb)
  %new = call <16 x float> @llvm.fma.v16f32(<16 x float> %v, <16 x float> %g,
                                            <16 x float> %a3)
  %gy = call <16 x float> @llvm.x86.avx512.vpermi2var.ps.512(<16 x float> %ya, <16 x i32> %ii,
                                                               <16 x float> %yb)
  %newc = call <16 x float> @llvm.fma.v16f32(<16 x float> %v, <16 x float> %gy,
                                             <16 x float> %c3)
  %q1 = add i64 %q, 1
  %more = icmp slt i64 %q1, %qe
  br i1 %more, label %slot, label %block_end
block_end:
  %ea0 = phi <16 x float> [%ba0, %block], [%new, %slot]
  %ea1 = phi <16 x float> [%ba1, %block], [%a0, %slot]
  %ea2 = phi <16 x float> [%ba2, %block], [%a1, %slot]
  %ea3 = phi <16 x float> [%ba3, %block], [%a2, %slot]
  %ec0 = phi <16 x float> [%bc0, %block], [%newc, %slot]
  %ec1 = phi <16 x float> [%bc1, %block], [%c0, %slot]
  %ec2 = phi <16 x float> [%bc2, %block], [%c1, %slot]
  %ec3 = phi <16 x float> [%bc3, %block], [%c2, %slot]
  %b1 = add i64 %b, 1
  %bmore = icmp slt i64 %b1, %nblocks
  br i1 %bmore, label %block, label %slice_end
slice_end:
  %s01 = fadd <16 x float> %ea0, %ea1
  %s23 = fadd <16 x float> %ea2, %ea3
  %sum = fadd <16 x float> %s01, %s23
  %oo = mul i64 %s, 16
  %op = getelementptr float, ptr %out, i64 %oo
  store <16 x float> %sum, ptr %op, align 4
  %r01 = fadd <16 x float> %ec0, %ec1
  %r23 = fadd <16 x float> %ec2, %ec3
  %sumy = fadd <16 x float> %r01, %r23
  %opy = getelementptr float, ptr %outy, i64 %oo
  store <16 x float> %sumy, ptr %opy, align 4
  %s1 = add i64 %s, 1
  %smore = icmp slt i64 %s1, %nslices
  br i1 %smore, label %slice, label %done
done:
  ret void
}
"""


class PermLayout(NamedTuple):
    """W in slots: ``vals`` (S·16,) float32, ``idx`` (S·16,) uint8, ``tile_ptr``
    (n_slices·n_blocks + 1,) int64 slot offsets; x and the output are padded."""

    vals: np.ndarray
    idx: np.ndarray
    tile_ptr: np.ndarray
    n_slices: int
    n_blocks: int
    n: int

    @property
    def padded_x(self) -> int:
        return self.n_blocks * BLOCK

    @property
    def padded_out(self) -> int:
        return self.n_slices * LANES

    @property
    def bytes_per_step(self) -> int:
        return int(self.vals.nbytes + self.idx.nbytes + self.tile_ptr.nbytes)


def available() -> bool:
    """True if the host CPU has AVX-512F and the kernel compiles."""
    try:
        return _compiled() is not None
    except Exception:  # pragma: no cover - depends on the host
        return False


class PermPattern(NamedTuple):
    """Where each of W's non-zeros (in CSR order) goes in the slot arrays."""

    pos: np.ndarray
    off: np.ndarray
    tile_ptr: np.ndarray
    n_slices: int
    n_blocks: int
    n: int
    nnz: int


def _pattern(w: sp.csr_array, scatter: bool = False
             ) -> tuple[PermPattern, np.ndarray, np.ndarray]:
    n = w.shape[0]
    n_slices = -(-n // LANES)
    n_blocks = -(-n // BLOCK)
    data = (np.ascontiguousarray(w.data, dtype=np.float64) if scatter
            else np.zeros(0, dtype=np.float64))
    pos, off, tile_ptr, vals, idx = _pattern_kernel(
        np.ascontiguousarray(w.indptr, dtype=np.int64),
        np.ascontiguousarray(w.indices, dtype=np.int32), data, scatter, n, n_slices,
        n_blocks)
    return PermPattern(pos, off, tile_ptr, n_slices, n_blocks, n, int(w.nnz)), vals, idx


@njit(cache=True, boundscheck=False, nogil=True)
def _pattern_kernel(indptr, cols, data, scatter, n, n_slices, n_blocks
                    ):  # pragma: no cover - compiled
    """(pos, off, tile_ptr, vals, idx): slot index × 16 + lane of each non-zero, its column
    offset in its 32-column block, the first slot of each 16×32 tile (rank of a non-zero in
    its (row, block) run; a tile's slot count is its longest run) and, if ``scatter``, the
    slot arrays filled with ``data`` (float32) and the offsets."""
    n_tiles = n_slices * n_blocks
    slots = np.zeros(n_tiles, dtype=np.int64)
    for r in range(n):
        base = (r >> 4) * n_blocks
        k = indptr[r]
        end = indptr[r + 1]
        while k < end:
            blk = cols[k] >> 5
            start = k
            while k < end and (cols[k] >> 5) == blk:
                k += 1
            run = k - start
            if run > slots[base + blk]:
                slots[base + blk] = run
    tile_ptr = np.zeros(n_tiles + 1, dtype=np.int64)
    for t in range(n_tiles):
        tile_ptr[t + 1] = tile_ptr[t] + slots[t]
    nnz = indptr[n]
    pos = np.empty(nnz, dtype=np.int64)
    off = np.empty(nnz, dtype=np.uint8)
    if scatter:
        vals = np.zeros(tile_ptr[n_tiles] * LANES, dtype=np.float32)
        idx = np.zeros(tile_ptr[n_tiles] * LANES, dtype=np.uint8)
    else:
        vals = np.zeros(0, dtype=np.float32)
        idx = np.zeros(0, dtype=np.uint8)
    for r in range(n):
        base = (r >> 4) * n_blocks
        lane = r & 15
        prev = -1
        rank = 0
        for k in range(indptr[r], indptr[r + 1]):
            c = cols[k]
            blk = c >> 5
            rank = rank + 1 if blk == prev else 0
            prev = blk
            q = (tile_ptr[base + blk] + rank) * LANES + lane
            pos[k] = q
            off[k] = c & 31
            if scatter:
                vals[q] = data[k]
                idx[q] = c & 31
    return pos, off, tile_ptr, vals, idx


def build_layout(w: sp.csr_array) -> PermLayout:
    """Deal W's non-zeros into 16×32 tiles and one-non-zero-per-row slots (one pass computes
    the slot pattern and fills the slots)."""
    return build_layout_with_positions(w)[0]


def build_layout_with_positions(w: sp.csr_array) -> tuple[PermLayout, np.ndarray]:
    """:func:`build_layout` and the slot position of each of W's non-zeros in (sorted) CSR
    order, for :func:`refill_layout`."""
    w = sp.csr_array(w)
    w.sort_indices()
    pat, vals, idx = _pattern(w, scatter=True)
    return PermLayout(vals, idx, pat.tile_ptr, pat.n_slices, pat.n_blocks, pat.n), pat.pos


def refill_layout(layout: PermLayout, positions: np.ndarray, data: np.ndarray) -> PermLayout:
    """The layout of a matrix with the same sparsity pattern and CSR values ``data`` (float64,
    rounded to float32 once, so equal to :func:`build_layout` of that matrix); the slot
    pattern and offsets are shared, treat them as read-only.

    (Scaling the float32 slots of the unit W instead rounded every weight twice: a reservoir
    built from its seed then stepped differently from the same reservoir loaded from its
    saved float64 W.)"""
    vals = np.zeros_like(layout.vals)
    vals[positions] = np.asarray(data, dtype=np.float32)
    return layout._replace(vals=vals)


@cache
def _compiled() -> tuple[object, int, int] | None:
    import llvmlite.binding as llvm

    features = llvm.get_host_cpu_features()
    if not features.get("avx512f", False):
        return None
    llvm.initialize_native_target()
    llvm.initialize_native_asmprinter()
    target = llvm.Target.from_default_triple()
    tm = target.create_target_machine(cpu=llvm.get_host_cpu_name(),
                                      features=features.flatten(), opt=3)
    mod = llvm.parse_assembly(_IR)
    mod.verify()
    engine = llvm.create_mcjit_compiler(mod, tm)
    engine.finalize_object()
    return (engine, engine.get_function_address("perm_matvec"),
            engine.get_function_address("perm_matvec2"))


PERM_CFUNC = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                              ctypes.c_int64)


PERM2_CFUNC = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                               ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                               ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64)


def _addresses() -> tuple[object, int, int]:
    compiled = _compiled()
    if compiled is None:
        raise RuntimeError("the perm layout needs a CPU with AVX-512F")
    return compiled


@cache
def perm_matvec_cfunc() -> ctypes._CFuncPtr:
    """The compiled kernel as a ctypes function (callable from Python and from numba)."""
    return PERM_CFUNC(_addresses()[1])


@cache
def perm_matvec2_cfunc() -> ctypes._CFuncPtr:
    """The paired kernel: ``out = W·x`` and ``outy = W·y`` in one pass over W's slots.

    Each slot's values and offsets are loaded once and used for both vectors; each vector
    has its own four accumulators, updated in the same order as :func:`perm_matvec_cfunc`'s,
    so each product is bit-for-bit the single kernel's (no fast-math: no reassociation).
    """
    return PERM2_CFUNC(_addresses()[2])


def perm_matvec(layout: PermLayout, x_padded: np.ndarray, out_padded: np.ndarray) -> None:
    """``out[:n] = W · x[:n]`` (Python entry point; the step kernels call the C pointer)."""
    f = perm_matvec_cfunc()
    f(layout.vals.ctypes.data, layout.idx.ctypes.data, layout.tile_ptr.ctypes.data,
      x_padded.ctypes.data, out_padded.ctypes.data, layout.n_slices, layout.n_blocks)


@cache
def perm_kernels() -> tuple[object, object]:
    """(step, run) numba kernels over the perm layout, compiled on first use.

    Not cached to disk: they call the JIT-compiled C kernel through its address, which
    changes from process to process.
    """
    from numba import njit

    from graspstate.predictor.kernels import drive_leak_fast32

    cf = perm_matvec_cfunc()

    @njit(boundscheck=False, nogil=True)
    def step(vals, idx, tptr, ns, nb, w_in_t, bias, leak_rate, u, x, xpad, rec):
        # pragma: no cover - compiled
        n = x.shape[0]
        for i in range(n):
            xpad[i] = x[i]
        cf(vals.ctypes.data, idx.ctypes.data, tptr.ctypes.data, xpad.ctypes.data,
           rec.ctypes.data, ns, nb)
        drive_leak_fast32(w_in_t, bias, leak_rate, u, x, rec)

    @njit(boundscheck=False, nogil=True)
    def run(vals, idx, tptr, ns, nb, w_in_t, bias, leak_rate, U, x, xpad, rec, out):
        # pragma: no cover - compiled
        n = x.shape[0]
        for t in range(U.shape[0]):
            for i in range(n):
                xpad[i] = x[i]
            cf(vals.ctypes.data, idx.ctypes.data, tptr.ctypes.data, xpad.ctypes.data,
               rec.ctypes.data, ns, nb)
            drive_leak_fast32(w_in_t, bias, leak_rate, U[t], x, rec)
            out[t, :] = x

    return step, run


@cache
def perm_pair_run() -> object:
    """numba kernel: two equal-length input sequences through the reservoir at once.

    ``run2(..., U, V, x, y, xpad, ypad, rec, recy, out, outy)`` leaves in ``out`` and
    ``outy`` exactly what two calls of :func:`perm_kernels`' ``run`` would (the paired
    mat-vec is bit-for-bit the single one and the leak update is the same function), for
    about the cost of one on a memory-bound step: W's slots are read once per step.
    """
    from numba import njit

    from graspstate.predictor.kernels import drive_leak_fast32

    cf2 = perm_matvec2_cfunc()

    @njit(boundscheck=False, nogil=True)
    def run2(vals, idx, tptr, ns, nb, w_in_t, bias, leak_rate, U, V, x, y, xpad, ypad, rec,
             recy, out, outy):  # pragma: no cover - compiled
        n = x.shape[0]
        for t in range(U.shape[0]):
            for i in range(n):
                xpad[i] = x[i]
                ypad[i] = y[i]
            cf2(vals.ctypes.data, idx.ctypes.data, tptr.ctypes.data, xpad.ctypes.data,
                rec.ctypes.data, ypad.ctypes.data, recy.ctypes.data, ns, nb)
            drive_leak_fast32(w_in_t, bias, leak_rate, U[t], x, rec)
            drive_leak_fast32(w_in_t, bias, leak_rate, V[t], y, recy)
            out[t, :] = x
            outy[t, :] = y

    return run2


DGKS_ETA = 0.7071067811865476
ARNOLDI_STEPS = 60
ARNOLDI_PRE = 16


@cache
def perm_arnoldi() -> object:
    """numba Arnoldi on W^k over the perm mat-vec: classical Gram–Schmidt, repeated once
    only when it cancelled most of the vector (‖w‖ dropped below 1/√2 of its norm, the
    Daniel–Gragg–Kaufman–Stewart criterion), which is what keeps the basis orthogonal.

    ``arnoldi(vals, idx, tptr, ns, nb, power, pre, V, H, xpad, rec) -> m_done`` first
    replaces the unit start vector in row 0 of V by ``(W^power)^pre`` times it (normalised
    after every W^power: a few power-method steps that tilt it towards the outer
    eigenvectors at no Gram–Schmidt cost), then fills the Krylov basis V (m+1, n) of
    W^power and the Hessenberg matrix H (m+1, m), in float64 apart from the float32
    products. Compiled on first use.
    """
    from numba import njit

    cf = perm_matvec_cfunc()

    @njit(boundscheck=False, nogil=True, fastmath=True)
    def apply_power(vals, idx, tptr, ns, nb, power, v, xpad, rec):  # pragma: no cover
        """rec <- W^power v (float32 products through xpad)."""
        for i in range(v.shape[0]):
            xpad[i] = v[i]
        for p in range(power):
            if p > 0:
                for i in range(v.shape[0]):
                    xpad[i] = rec[i]
            cf(vals.ctypes.data, idx.ctypes.data, tptr.ctypes.data, xpad.ctypes.data,
               rec.ctypes.data, ns, nb)

    @njit(boundscheck=False, nogil=True, fastmath=True)
    def arnoldi(vals, idx, tptr, ns, nb, power, pre, V, H, xpad, rec):  # pragma: no cover
        m = H.shape[1]
        n = V.shape[1]
        w = np.empty(n)
        for _ in range(pre):  # V[0] <- W^power V[0] / ‖·‖, ``pre`` times
            apply_power(vals, idx, tptr, ns, nb, power, V[0], xpad, rec)
            norm = 0.0
            for i in range(n):
                norm += np.float64(rec[i]) * rec[i]
            norm = np.sqrt(norm)
            if norm == 0.0:
                break
            for i in range(n):
                V[0, i] = rec[i] / norm
        for j in range(m):
            apply_power(vals, idx, tptr, ns, nb, power, V[j], xpad, rec)
            norm = 0.0
            for i in range(n):
                w[i] = rec[i]
                norm += w[i] * w[i]
            norm = np.sqrt(norm)
            for _ in range(2):
                before = norm
                for k in range(j + 1):
                    h = 0.0
                    for i in range(n):
                        h += V[k, i] * w[i]
                    H[k, j] += h
                    for i in range(n):
                        w[i] -= h * V[k, i]
                norm = 0.0
                for i in range(n):
                    norm += w[i] * w[i]
                norm = np.sqrt(norm)
                if norm > DGKS_ETA * before:  # little cancellation: no second pass needed
                    break
            H[j + 1, j] = norm
            if norm < 1e-12:
                return j + 1
            for i in range(n):
                V[j + 1, i] = w[i] / norm
        return m

    return arnoldi


ARNOLDI_POWER = 4


def spectral_radius_perm(w: sp.csr_array, m: int = ARNOLDI_STEPS, power: int = ARNOLDI_POWER,
                         layout: PermLayout | None = None, pre: int = ARNOLDI_PRE) -> float:
    """ρ(W) = ρ(W^k)^(1/k), ρ(W^k) ≈ the largest |Ritz value| of ``m`` Arnoldi steps on W^k.

    Raising W to the power k = 4 spreads the crowded outer eigenvalues of a random matrix
    apart (|λ|⁴). The start vector is first pushed ``pre`` = 16 power steps towards the
    outer eigenvectors ((W⁴)¹⁶ times the constant vector, 64 products without
    Gram–Schmidt), then 60 Arnoldi steps (240 products) follow: 304 float32 products in
    all, and the 60 × 60 Hessenberg eigenvalues come from LAPACK's ``dlahqr`` directly
    (:func:`hessenberg_eigvals`). Measured on 96 random 628-unit reservoirs at 18.4 %
    connectivity (seeds 300–395, against LAPACK's dense eigenvalues): relative error
    ≤ 2.4e-6, median 6e-9 (80 plain W⁴ steps without the power steps: ≤ 1e-7 but 1.5 ms
    slower; 60 steps after 10 power steps: ≤ 1.5e-5). The tests bound it by 1e-5.
    """
    lay = layout if layout is not None else build_layout(w)
    n = w.shape[0]
    m = min(m, n)
    V = np.zeros((m + 1, n))
    V[0] = 1.0 / np.sqrt(n)
    H = np.zeros((m + 1, m))
    xpad = np.zeros(lay.padded_x, dtype=np.float32)
    rec = np.zeros(lay.padded_out, dtype=np.float32)
    done = perm_arnoldi()(lay.vals, lay.idx, lay.tile_ptr, lay.n_slices, lay.n_blocks,
                          power, pre, V, H, xpad, rec)
    rho_k = float(np.max(np.abs(hessenberg_eigvals(H[:done, :done]))))
    return rho_k ** (1.0 / power)


@cache
def _dlahqr() -> ctypes._CFuncPtr:
    """LAPACK's ``dlahqr`` (double-shift QR of a Hessenberg matrix), from SciPy's
    ``cython_lapack`` function table: the same library SciPy's own ``eigvals`` calls."""
    import scipy.linalg.cython_lapack as cython_lapack

    capsule = cython_lapack.__pyx_capi__["dlahqr"]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype = ctypes.c_void_p
    get_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    address = get_pointer(capsule, get_name(capsule))
    return ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * 14))(address)


def hessenberg_eigvals(h: np.ndarray) -> np.ndarray:
    """Eigenvalues of an upper Hessenberg matrix (entries below the subdiagonal ignored).

    Calls LAPACK's ``dlahqr`` directly (eigenvalues only, no Schur form): ``eigvals`` would
    first balance and reduce the already-Hessenberg matrix (``dgebal``, ``dgehrd``) and, from
    75 rows on, switch to the multishift ``dlaqr0``, which for an 80 × 80 matrix took 1.6 ms
    here against ~0.5 ms at 60 rows. Falls back to ``scipy.linalg.eigvals`` if the QR
    iteration does not converge.
    """
    import scipy.linalg

    m = h.shape[0]
    a = np.array(np.triu(h, -1), dtype=np.float64, order="F")
    wr = np.zeros(m)
    wi = np.zeros(m)
    z = np.zeros(1)
    ints = np.array([0, 0, m, 1, m, m, 1, m, 1, 0], dtype=np.int32)  # wantt wantz n ilo ihi
    p = [ints[i:].ctypes.data for i in range(10)]                     # ldh iloz ihiz ldz info
    _dlahqr()(p[0], p[1], p[2], p[3], p[4], a.ctypes.data, p[5], wr.ctypes.data,
              wi.ctypes.data, p[6], p[7], z.ctypes.data, p[8], p[9])
    if ints[9] != 0:
        return scipy.linalg.eigvals(h, check_finite=False)
    return wr + 1j * wi
