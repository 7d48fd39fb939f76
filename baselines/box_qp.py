"""Batched dense box-constrained QPs, min ½ zᵀ H z + gᵀ z s.t. lo ≤ z ≤ hi, by library solvers.

One class per solver, one interface: ``solve(hess, grad, lo, hi, rows)`` on a batch
(N, n, n), (N, n), (N, n), (N, n) solves the problems of ``rows`` (every row when None)
and returns their solutions (len(rows), n) (NaN where the solver gave no finite iterate)
and a mask of those solved to tolerance; ``accept(mask, z)`` records solutions found
without the solver (the unconstrained minimiser, inside the box: no bound active) as the
next warm start; ``forget(mask)`` drops the warm start of robots whose episode restarts.
Each solver warm-starts from its previous solution shifted by one stage (``shift``
entries, the input size), the MPC's usual guess.
The solvers are imported inside the classes (heavy optional integrations, STYLE 15).

``SOLVERS`` maps the names accepted by :class:`baselines.mpc.MPC` to the classes; the
comparison that chose the default is in ``docs/mpc.md``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["SOLVERS", "DaqpBatch", "OsqpBatch", "PiqpBatch", "ProxqpBatch"]


def _shifted(z: np.ndarray, shift: int) -> np.ndarray:
    """The previous plan moved one stage ahead, its last stage repeated."""
    return np.concatenate([z[..., shift:], z[..., -shift:]], axis=-1)


_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _pool() -> ThreadPoolExecutor | None:
    """A thread pool of numba's thread count (None for one thread), shared by the batches."""
    global _POOL
    import numba

    threads = numba.get_num_threads()
    if threads < 2:
        return None
    if _POOL is None or _POOL[0] != threads:
        if _POOL is not None:
            _POOL[1].shutdown(wait=False)
        _POOL = threads, ThreadPoolExecutor(threads, thread_name_prefix="daqp")
    return _POOL[1]


class _Batch:
    """Common state: the previous solutions, for the shifted warm start."""

    #: absolute slack, on top of which a solution counts as meeting its bounds
    bound_tol = 1e-6

    def __init__(self, n: int, size: int, shift: int, eps: float, max_iter: int) -> None:
        self.n, self.size, self.shift = n, size, shift
        self.eps, self.max_iter = eps, max_iter
        self.last = np.full((n, size), np.nan)

    def forget(self, mask: np.ndarray) -> None:
        self.last[mask] = np.nan

    def accept(self, mask: np.ndarray, z: np.ndarray) -> None:
        self.last[mask] = z[mask]

    def _which(self, rows: np.ndarray | None) -> np.ndarray:
        """The robots ``rows`` names (every robot when None), as indices."""
        return np.arange(self.n) if rows is None else np.asarray(rows, dtype=np.int64)

    def guess(self, i: int) -> np.ndarray | None:
        z = self.last[i]
        return None if np.isnan(z[0]) else _shifted(z, self.shift)


class DaqpBatch(_Batch):
    """DAQP (dual active set), one call per robot, warm-started with the shifted active set."""

    bound_tol = 1e-6  # DAQP's default primal tolerance

    def __init__(self, n, size, shift, eps, max_iter) -> None:
        import daqp  # fail at construction, not at the first step

        super().__init__(n, size, shift, eps, max_iter)
        self._daqp = daqp
        self.sense = np.zeros((n, size), dtype=np.int32)
        self._a = np.zeros((0, size))

    def forget(self, mask: np.ndarray) -> None:
        super().forget(mask)
        self.sense[mask] = 0

    def accept(self, mask: np.ndarray, z: np.ndarray) -> None:
        super().accept(mask, z)
        self.sense[mask] = 0

    def solve(self, hess, grad, lo, hi, rows=None):
        rows = self._which(rows)
        z = np.full((len(rows), self.size), np.nan)
        solved = np.zeros(len(rows), dtype=bool)

        def one(j: int) -> None:
            i = rows[j]
            sense = _shifted(self.sense[i], self.shift)
            x, _, flag, info = self._daqp.solve(
                hess[i], grad[i], self._a, hi[i], lo[i], sense, iter_limit=self.max_iter
            )
            solved[j] = flag > 0
            if np.all(np.isfinite(x)):
                z[j] = x
                lam = np.asarray(info["lam"])
                # active bounds for the next step's warm start: 1 = active, +2 = at the lower
                self.sense[i] = np.where(lam != 0, np.where(lam < 0, 3, 1), 0)
            else:
                self.sense[i] = 0

        # DAQP releases the GIL while it solves: the robots' problems, independent and
        # each solved alone, run on the threads numba's kernels use (NUMBA_NUM_THREADS).
        pool = _pool() if len(rows) >= 2 else None
        if pool is None:
            for j in range(len(rows)):
                one(j)
        else:
            list(pool.map(one, range(len(rows))))
        self.last[rows] = z
        return z, solved


class ProxqpBatch(_Batch):
    """ProxQP (proxsuite, dense, box constraints), one problem per robot, warm-started."""

    def __init__(self, n, size, shift, eps, max_iter) -> None:
        from proxsuite import proxqp

        super().__init__(n, size, shift, eps, max_iter)
        self._proxqp = proxqp
        self.qps = []
        for _ in range(n):
            qp = proxqp.dense.QP(size, 0, 0, True)
            qp.settings.eps_abs = eps
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = max_iter
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.settings.verbose = False
            self.qps.append(qp)
        self.ready = np.zeros(n, dtype=bool)

    def solve(self, hess, grad, lo, hi, rows=None):
        rows = self._which(rows)
        z = np.full((len(rows), self.size), np.nan)
        solved = np.zeros(len(rows), dtype=bool)
        ok = self._proxqp.QPSolverOutput.PROXQP_SOLVED
        for j, i in enumerate(rows):
            qp = self.qps[i]
            if not self.ready[i]:
                qp.init(hess[i], grad[i], None, None, None, None, None, lo[i], hi[i])
                self.ready[i] = True
            else:
                qp.update(H=hess[i], g=grad[i], l_box=lo[i], u_box=hi[i])
            guess = self.guess(i)
            if guess is not None:
                qp.solve(guess, None, None)
            else:
                qp.solve()
            solved[j] = qp.results.info.status == ok
            x = qp.results.x
            if np.all(np.isfinite(x)):
                z[j] = x
        self.last[rows] = z
        return z, solved


class PiqpBatch(_Batch):
    """PIQP (dense interior point), one solver per robot (interior points do not warm-start)."""

    def __init__(self, n, size, shift, eps, max_iter) -> None:
        import piqp

        super().__init__(n, size, shift, eps, max_iter)
        self._piqp = piqp
        self.solvers = []
        for _ in range(n):
            s = piqp.DenseSolver()
            s.settings.eps_abs = eps
            s.settings.eps_rel = 0.0
            s.settings.max_iter = max_iter
            s.settings.verbose = False
            self.solvers.append(s)
        self.ready = np.zeros(n, dtype=bool)

    def solve(self, hess, grad, lo, hi, rows=None):
        rows = self._which(rows)
        z = np.full((len(rows), self.size), np.nan)
        solved = np.zeros(len(rows), dtype=bool)
        for j, i in enumerate(rows):
            s = self.solvers[i]
            h = np.asfortranarray(hess[i])
            if not self.ready[i]:
                s.setup(h, grad[i], x_l=lo[i], x_u=hi[i])
                self.ready[i] = True
            else:
                s.update(P=h, c=grad[i], x_l=lo[i], x_u=hi[i])
            status = s.solve()
            solved[j] = status == self._piqp.PIQP_SOLVED
            x = np.asarray(s.result.x)
            if np.all(np.isfinite(x)):
                z[j] = x
        self.last[rows] = z
        return z, solved


class OsqpBatch(_Batch):
    """OSQP over the whole batch: one block-diagonal problem, set up once, updated each step."""

    def __init__(self, n, size, shift, eps, max_iter) -> None:
        import osqp
        import scipy.sparse as sp

        super().__init__(n, size, shift, eps, max_iter)
        self.bound_tol = 10.0 * eps
        self._sp = sp
        block = sp.csc_matrix(np.triu(np.ones((size, size))))
        self._pattern = sp.block_diag([block] * n, format="csc")
        self._pattern.sort_indices()
        # values of a stacked (N, n, n) Hessian in the CSC order of the upper triangle
        rows, cols = self._pattern.nonzero()
        order = np.lexsort((rows, cols))
        rows, cols = rows[order], cols[order]
        self._flat = (cols // size) * size * size + (rows % size) * size + (cols % size)
        self.solver = osqp.OSQP()
        self.settings = dict(
            eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=False, verbose=False,
            warm_starting=True,
        )  # fmt: skip
        self.ready = False

    def solve(self, hess, grad, lo, hi, rows=None):
        """Solves the whole batch (one problem) and returns the ``rows`` asked for."""
        rows = self._which(rows)
        px = hess.reshape(-1)[self._flat]
        q, l, u = grad.reshape(-1), lo.reshape(-1), hi.reshape(-1)
        if not self.ready:
            p = self._pattern.copy()
            p.data = px
            eye = self._sp.identity(self.n * self.size, format="csc")
            self.solver.setup(p, q, eye, l, u, **self.settings)
            self.ready = True
        else:
            self.solver.update(Px=px, q=q, l=l, u=u)
        guess = np.where(np.isnan(self.last), 0.0, _shifted(self.last, self.shift))
        self.solver.warm_start(x=guess.reshape(-1))
        res = self.solver.solve(raise_error=False)
        solved = np.full(self.n, res.info.status_val == 1)
        if res.x is None or not np.all(np.isfinite(res.x)):
            z = np.full((self.n, self.size), np.nan)
        else:
            z = res.x.reshape(self.n, self.size).copy()
        self.last = z
        return z[rows], solved[rows]


SOLVERS: dict[str, type[_Batch]] = {
    "daqp": DaqpBatch,
    "proxqp": ProxqpBatch,
    "piqp": PiqpBatch,
    "osqp": OsqpBatch,
}
