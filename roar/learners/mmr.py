"""The maximum-margin dual shared by MMR, Joint SVM and Knowledge Propagation.

    maximise    f(α) = qᵀα − ½ αᵀ Q α
    subject to  0 ≤ α_i ≤ C_i                      (box)
                Σ_{i∈g} α_i ≤ C_g  for each group g (shared slack, optional)

with Q a Hadamard product of gathered kernel matrices plus an optional offset,

    Q_ij = (K_1[a_1(i), a_1(j)] · K_2[a_2(i), a_2(j)] + β) · K_3[a_3(i), a_3(j)],

(β > 0 is a regularised bias: a constant feature appended to the input),

which covers every use in ROAR without ever forming Q: Joint SVM is
K_x ∘ K_y (both indexed by the sample), Knowledge Propagation is
K_rows[b_i, b_j] · K_cols[u_i, u_j] · K_out[z_i, z_j] (eq. 2–8 of the paper).
A column of Q costs O(n) to build on the fly, so memory stays O(n) plus the
(small) factor matrices.

The solver is coordinate ascent with exact line search on a maintained
gradient g = q − Qα: a single-coordinate step is the exact maximiser along that
coordinate, clipped to the feasible interval; when a coordinate's group is
tight, a pairwise step along e_i − e_j (j the most violating member of the same
group, as in SMO) moves mass inside the group. Each step is an exact
minimisation of a convex quadratic along a feasible direction, so f increases
monotonically, and iterating over all coordinates and within-group pairs
converges to a point satisfying the KKT conditions (Luo & Tseng 1992; the
same argument as for SMO). The run stops when the largest KKT violation is
below ``tol`` (see :func:`kkt_violation`), which for a convex QP certifies
optimality.

``blocks`` tells the solver that Q is block diagonal (Knowledge Propagation's
per-row "poly-learning", eq. 6): then a column is built only over its block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

MAX_FACTORS = 3
# Q over the blocks (the whole of Q without blocks) is stored when it has at most this many entries (64 MB):
# a column is then a contiguous row instead of three gathers per entry, which made Knowledge Propagation's
# poly-coupled sweeps at 1000 x 1000, 5 % observed (2.5 M stored entries) several times faster
MAX_STORED_ENTRIES = 8_000_000


@dataclass(frozen=True)
class DualSolution:
    alpha: np.ndarray
    gradient: np.ndarray
    sweeps: int
    kkt_violation: float
    objective: float
    converged: bool
    seconds_per_sweep: float


@dataclass(frozen=True)
class HadamardKernel:
    """Q_ij = (F_1 · F_2 + offset) · F_3, each F_f gathered as factors[f][index[f][i], index[f][j]].

    With fewer than three factors the missing ones are constant 1; the offset
    always sits before the last factor (the output kernel in ROAR's learners).
    """

    factors: tuple[np.ndarray, ...]
    index: tuple[np.ndarray, ...]
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= len(self.factors) <= MAX_FACTORS or len(self.factors) != len(self.index):
            raise ValueError("a HadamardKernel needs one to three (factor, index) pairs")
        sizes = {len(ix) for ix in self.index}
        if len(sizes) != 1:
            raise ValueError("all index arrays must have the same length")

    @property
    def n(self) -> int:
        return len(self.index[0])

    def padded(self) -> tuple[list[np.ndarray], list[np.ndarray], float]:
        """Factors and indices padded to three with a constant 1 factor (numba needs a fixed arity).

        Two factors gathered by the same index are multiplied into one matrix
        first (the Joint SVM case, K_x ∘ K_ψ): a coordinate step then reads one
        row instead of two, and large products are kept in float32, which
        halves the memory traffic the solver is bound by (the gradient itself
        accumulates in float64).
        """
        factors = [np.asarray(f) for f in self.factors]
        index = [np.ascontiguousarray(ix, dtype=np.int64) for ix in self.index]
        offset = float(self.offset)
        if len(factors) == 2 and np.array_equal(index[0], index[1]):
            factors, index, offset = [(factors[0] + offset) * factors[1]], [index[0]], 0.0
        dtype = np.float32 if max(f.size for f in factors) >= 4_000_000 else np.float64
        factors = [np.ascontiguousarray(f, dtype=dtype) for f in factors]
        while len(factors) < MAX_FACTORS:
            factors.insert(len(factors) - 1 if len(factors) > 1 else 1, np.ones((1, 1), dtype=dtype))
            index.insert(len(index) - 1 if len(index) > 1 else 1, np.zeros(self.n, dtype=np.int64))
        return factors, index, offset

    def dense(self) -> np.ndarray:
        """Q as a dense matrix (for tests and small problems only)."""
        (f1, f2, f3), (a1, a2, a3), offset = self.padded()
        return (f1[np.ix_(a1, a1)] * f2[np.ix_(a2, a2)] + offset) * f3[np.ix_(a3, a3)]


@nb.njit(cache=True, nogil=True)
def _q_factors(f1, f2, f3, a1, a2, a3, off, i, j):
    return (f1[a1[i], a1[j]] * f2[a2[i], a2[j]] + off) * f3[a3[i], a3[j]]


@nb.njit(cache=True, nogil=True)
def _q(f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, i, j):
    """Q_ij: from the stored block rows when there are any (zero across blocks), else from the factors."""
    if dense.shape[0] > 0:
        if blo[i] <= j < bhi[i]:
            return dense[start[i] + j - blo[i]]
        return 0.0
    return _q_factors(f1, f2, f3, a1, a2, a3, off, i, j)


@nb.njit(cache=True, nogil=True)
def _axpy_column(f1, f2, f3, a1, a2, a3, off, dense, start, i, step, grad, lo, hi):
    """grad[lo:hi] -= step * Q[lo:hi, i]"""
    if dense.shape[0] > 0:  # a contiguous row: no gathers, and the compiler vectorises it
        row = start[i] - lo
        for j in range(lo, hi):
            grad[j] -= step * dense[row + j]
        return
    r1 = f1[a1[i]]
    r2 = f2[a2[i]]
    r3 = f3[a3[i]]
    for j in range(lo, hi):
        grad[j] -= step * (r1[a1[j]] * r2[a2[j]] + off) * r3[a3[j]]


@nb.njit(cache=True, nogil=True)
def _block_rows(f1, f2, f3, a1, a2, a3, off, blo, bhi):
    """Every variable's row of Q over its own block, concatenated, and where each row starts."""
    n = a1.shape[0]
    start = np.empty(n, dtype=np.int64)
    total = 0
    for i in range(n):
        start[i] = total
        total += bhi[i] - blo[i]
    dense = np.empty(total)
    for i in range(n):
        for j in range(blo[i], bhi[i]):
            dense[start[i] + j - blo[i]] = _q_factors(f1, f2, f3, a1, a2, a3, off, i, j)
    return dense, start


EPS = 1e-12  # a multiplier this close to a bound counts as at the bound


@nb.njit(cache=True, nogil=True)
def _violation(alpha, grad, ub, group, gcap, gsum, gptr, gidx, tight_tol):
    worst = 0.0
    n = alpha.shape[0]
    for i in range(n):
        if group[i] >= 0 and gcap[group[i]] - gsum[group[i]] <= tight_tol:
            continue  # handled per group below
        v = 0.0
        if alpha[i] < ub[i] - EPS and grad[i] > v:
            v = grad[i]
        if alpha[i] > EPS and -grad[i] > v:
            v = -grad[i]
        if v > worst:
            worst = v
    for g in range(gcap.shape[0]):
        if gcap[g] - gsum[g] > tight_tol:
            continue
        up = 0.0  # mu_g >= 0 and >= grad of every member that could still grow
        down = np.inf
        for p in range(gptr[g], gptr[g + 1]):
            i = gidx[p]
            if alpha[i] < ub[i] - EPS and grad[i] > up:
                up = grad[i]
            if alpha[i] > EPS and grad[i] < down:
                down = grad[i]
        if down < np.inf and up - down > worst:
            worst = up - down
    return worst


@nb.njit(cache=True, nogil=True)
def _smallest_gradient(lo, hi, gidx, alpha, grad, skip, below, tiny):
    """The member gidx[lo:hi] (not ``skip``) with alpha > 0 and the smallest gradient under ``below``, or -1."""
    best = -1
    best_g = below
    for p in range(lo, hi):
        j = gidx[p]
        if j != skip and alpha[j] > tiny and grad[j] < best_g:
            best_g = grad[j]
            best = j
    return best


@nb.njit(cache=True, nogil=True)
def _sweep_order(blo, bhi):
    """A random order of the variables that visits one block at a time (blocks in random order).

    Any order of the coordinates converges; this one keeps a block's rows of
    Q and its gradient entries in cache while they are used, instead of
    jumping between blocks at every step. One block (no blocks given) is a
    plain random permutation.
    """
    n = blo.shape[0]
    if n == 0 or (blo[0] == 0 and bhi[0] == n):
        return np.random.permutation(n)
    firsts = np.flatnonzero(blo == np.arange(n))  # the first variable of every block
    order = np.empty(n, dtype=np.int64)
    k = 0
    for b in np.random.permutation(firsts.shape[0]):
        lo = firsts[b]
        size = bhi[lo] - lo
        order[k : k + size] = lo + np.random.permutation(size)
        k += size
    return order


@nb.njit(cache=True, nogil=True)
def _solve(
    f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, ub, group, gcap, gptr, gidx, alpha, grad, tol, max_sweeps, seed
):
    n = alpha.shape[0]
    np.random.seed(seed)
    gsum = np.zeros(gcap.shape[0])
    for i in range(n):
        if group[i] >= 0:
            gsum[group[i]] += alpha[i]
    tiny = EPS
    tight_tol = 1e-9 * (1.0 + np.max(gcap)) if gcap.shape[0] > 0 else 0.0
    sweeps = 0
    partner = np.full(gcap.shape[0], -1, dtype=np.int64)
    viol = _violation(alpha, grad, ub, group, gcap, gsum, gptr, gidx, tight_tol)
    while viol > tol and sweeps < max_sweeps:
        order = _sweep_order(blo, bhi)
        # each tight group's member with the smallest gradient, refreshed once a sweep: a pair step needs
        # only a member below i's gradient, and one scan per group and sweep replaces one per blocked step
        for g in range(gcap.shape[0]):
            partner[g] = _smallest_gradient(gptr[g], gptr[g + 1], gidx, alpha, grad, -1, np.inf, tiny)
        for k in range(n):
            i = order[k]
            qii = _q(f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, i, i)
            if qii <= tiny:
                continue
            gi = group[i]
            hi = ub[i] - alpha[i]
            if gi >= 0:
                room = gcap[gi] - gsum[gi]
                if room < hi:
                    hi = room
            lo = -alpha[i]
            step = grad[i] / qii
            if step > hi:
                step = hi
            if step < lo:
                step = lo
            if step > tiny or step < -tiny:
                alpha[i] += step
                if gi >= 0:
                    gsum[gi] += step
                _axpy_column(f1, f2, f3, a1, a2, a3, off, dense, start, i, step, grad, blo[i], bhi[i])
            elif gi >= 0 and gcap[gi] - gsum[gi] <= tight_tol and alpha[i] < ub[i] - tiny and grad[i] > 0.0:
                # tight group: move mass to i from a member with a smaller gradient (this sweep's smallest)
                best = partner[gi]
                if best < 0 or best == i or alpha[best] <= tiny or grad[best] >= grad[i]:
                    best = _smallest_gradient(gptr[gi], gptr[gi + 1], gidx, alpha, grad, i, grad[i], tiny)
                    partner[gi] = best
                if best >= 0:
                    j = best
                    qjj = _q(f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, j, j)
                    curv = qii + qjj - 2.0 * _q(f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, i, j)
                    if curv > tiny:
                        t = (grad[i] - grad[j]) / curv
                        cap = alpha[j]
                        if ub[i] - alpha[i] < cap:
                            cap = ub[i] - alpha[i]
                        if t > cap:
                            t = cap
                        if t > tiny:
                            alpha[i] += t
                            alpha[j] -= t
                            _axpy_column(f1, f2, f3, a1, a2, a3, off, dense, start, i, t, grad, blo[i], bhi[i])
                            _axpy_column(f1, f2, f3, a1, a2, a3, off, dense, start, j, -t, grad, blo[j], bhi[j])
        sweeps += 1
        viol = _violation(alpha, grad, ub, group, gcap, gsum, gptr, gidx, tight_tol)
    return sweeps, viol


@nb.njit(cache=True, nogil=True)
def _initial_gradient(f1, f2, f3, a1, a2, a3, off, dense, start, blo, bhi, q, alpha):
    grad = q.copy()
    for j in range(alpha.shape[0]):
        if alpha[j] != 0.0:
            _axpy_column(f1, f2, f3, a1, a2, a3, off, dense, start, j, alpha[j], grad, blo[j], bhi[j])
    return grad


def _groups(groups: np.ndarray | None, n: int, group_caps: np.ndarray | float | None):
    if groups is None:
        return np.full(n, -1, dtype=np.int64), np.zeros(0), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    group = np.asarray(groups, dtype=np.int64)
    if group.shape != (n,):
        raise ValueError("groups must give one group id (or -1) per variable")
    n_groups = int(group.max()) + 1 if n and group.max() >= 0 else 0
    caps = np.broadcast_to(np.asarray(group_caps, dtype=np.float64), (n_groups,)).copy()
    members = np.flatnonzero(group >= 0)
    members = members[np.argsort(group[members], kind="stable")]
    ptr = np.zeros(n_groups + 1, dtype=np.int64)
    np.add.at(ptr, group[members] + 1, 1)
    return group, caps, np.cumsum(ptr), members.astype(np.int64)


def _feasible_start(alpha0: np.ndarray, ub: np.ndarray, group: np.ndarray, caps: np.ndarray) -> np.ndarray:
    alpha = np.clip(np.asarray(alpha0, dtype=np.float64), 0.0, ub)
    for g in range(len(caps)):
        members = group == g
        total = alpha[members].sum()
        if total > caps[g]:
            alpha[members] *= caps[g] / total
    return alpha


def solve_dual(
    kernel: HadamardKernel,
    q: np.ndarray | float = 1.0,
    C: np.ndarray | float = 1.0,
    groups: np.ndarray | None = None,
    group_caps: np.ndarray | float | None = None,
    blocks: np.ndarray | None = None,
    alpha0: np.ndarray | None = None,
    tol: float = 1e-3,
    max_sweeps: int = 1000,
    random_state: int = 0,
) -> DualSolution:
    """Solve the max-margin dual; see the module docstring for the problem.

    ``groups`` gives each variable a group id (or -1 for none) with caps
    ``group_caps`` (default: C). ``blocks`` gives each variable a block id such
    that Q is zero between blocks; variables must then be sorted by block.
    ``alpha0`` warm-starts the solver (it is projected onto the feasible set).
    """
    import time

    n = kernel.n
    q_vec = np.broadcast_to(np.asarray(q, dtype=np.float64), (n,)).copy()
    ub = np.broadcast_to(np.asarray(C, dtype=np.float64), (n,)).copy()
    if np.any(ub < 0) or not np.all(np.isfinite(ub)):
        raise ValueError("C must be finite and non-negative")
    group, caps, gptr, gidx = _groups(groups, n, ub.max(initial=0.0) if group_caps is None else group_caps)
    if blocks is None:
        blo, bhi = np.zeros(n, dtype=np.int64), np.full(n, n, dtype=np.int64)
    else:
        block = np.asarray(blocks, dtype=np.int64)
        if np.any(np.diff(block) < 0):
            raise ValueError("variables must be sorted by block")
        starts = np.searchsorted(block, block, side="left")
        ends = np.searchsorted(block, block, side="right")
        blo, bhi = starts.astype(np.int64), ends.astype(np.int64)
    alpha = np.zeros(n) if alpha0 is None else _feasible_start(alpha0, ub, group, caps)
    (f1, f2, f3), (a1, a2, a3), offset = kernel.padded()
    if int((bhi - blo).sum()) <= MAX_STORED_ENTRIES:
        dense, start = _block_rows(f1, f2, f3, a1, a2, a3, offset, blo, bhi)
    else:
        dense, start = np.zeros(0), np.zeros(0, dtype=np.int64)
    grad = _initial_gradient(f1, f2, f3, a1, a2, a3, offset, dense, start, blo, bhi, q_vec, alpha)
    started = time.perf_counter()
    sweeps, viol = _solve(
        f1,
        f2,
        f3,
        a1,
        a2,
        a3,
        offset,
        dense,
        start,
        blo,
        bhi,
        ub,
        group,
        caps,
        gptr,
        gidx,
        alpha,
        grad,
        tol,
        max_sweeps,
        random_state,
    )
    elapsed = time.perf_counter() - started
    objective = float(q_vec @ alpha - 0.5 * alpha @ (q_vec - grad))
    return DualSolution(
        alpha=alpha,
        gradient=grad,
        sweeps=int(sweeps),
        kkt_violation=float(viol),
        objective=objective,
        converged=bool(viol <= tol),
        seconds_per_sweep=elapsed / max(int(sweeps), 1),
    )


def kkt_violation(
    Q: np.ndarray,
    q: np.ndarray,
    alpha: np.ndarray,
    C: np.ndarray | float,
    groups: np.ndarray | None = None,
    group_caps: np.ndarray | float | None = None,
) -> float:
    """Largest KKT violation of ``alpha`` for a dense problem (for tests and diagnostics).

    Stationarity: g_i = μ_g + ν_i − λ_i with λ, ν, μ ≥ 0 complementary to their
    constraints. A member that can still grow needs g_i ≤ μ_g, one that can
    shrink needs g_i ≥ μ_g, and μ_g > 0 only for a tight group.
    """
    n = len(alpha)
    ub = np.broadcast_to(np.asarray(C, dtype=np.float64), (n,)).copy()
    group, caps, gptr, gidx = _groups(groups, n, ub.max(initial=0.0) if group_caps is None else group_caps)
    grad = np.asarray(q, dtype=np.float64) - Q @ alpha
    gsum = np.zeros(len(caps))
    np.add.at(gsum, group[group >= 0], alpha[group >= 0])
    return float(_violation(alpha, grad, ub, group, caps, gsum, gptr, gidx, 1e-9 * (1 + caps.max(initial=0.0))))
