"""QP backends of the linear MPC (Sec. 3.1, Eq. 21):  min 0.5 U' H U + q' U  s.t.  l <= A U <= u.

Each backend is set up once with H and A and then only changes the vectors q, l, u.
``osqp`` and ``daqp`` are imported on setup, so each is needed only when its backend is chosen.
"""
from __future__ import annotations

import contextlib
import io
import sys
from typing import Protocol

import numpy as np
import scipy.sparse as sp

__all__ = ["QPSolver", "OSQPSolver", "OSQPFreshSolver", "DAQPSolver", "SOLVERS"]


class QPSolver(Protocol):
    """A persistent QP: matrices set once, vectors changed at every solve."""

    def setup(self, H, A):
        """Set the Hessian H (n, n) and the constraint matrix A (m, n), dense arrays."""

    def solve(self, q, l, u):
        """Solve; returns ``(x, status_ok, status_text, iterations)``."""

    def reset(self):
        """Forget the warm start."""

    def warm_start(self, x):
        """Start the next solve from the primal guess ``x`` (may be ignored)."""

    uses_primal_guess: bool
    """Whether :meth:`warm_start` is used (the shifted previous plan is built only then)."""


class OSQPSolver:
    """OSQP 1.x backend: one persistent workspace, ``update(q=, l=, u=)`` per solve.

    ``osqp`` is imported on setup, so it is needed only when this backend is chosen.
    """

    uses_primal_guess = True

    def __init__(self, settings):
        self.settings = settings
        self._solver = None
        self._x_guess = None

    def _osqp_settings(self):
        s = self.settings
        return dict(verbose=False, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                    polishing=s.polish, polish_refine_iter=s.polish_refine_iter,
                    scaling=s.scaling, warm_starting=s.warm_start)

    def setup(self, H, A):
        import osqp

        self._osqp = osqp
        n, m = H.shape[0], A.shape[0]
        self._m = m
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(H), format="csc"), np.zeros(n), sp.csc_matrix(A),
                           np.full(m, -np.inf), np.full(m, np.inf), **self._osqp_settings())

    def reset(self):
        self._x_guess = None
        if self._solver is not None:
            n = self._solver.n
            self._solver.warm_start(x=np.zeros(n), y=np.zeros(self._m))

    def warm_start(self, x):
        self._x_guess = np.asarray(x, dtype=float)

    def solve(self, q, l, u):
        self._solver.update(q=q, l=l, u=u)
        if self._x_guess is not None:
            self._solver.warm_start(x=self._x_guess)
            self._x_guess = None
        # OSQP 1.x prints one line per solve through sys.stdout even when not verbose
        with contextlib.redirect_stdout(io.StringIO()) as out:
            res = self._solver.solve(raise_error=False)
        _pass_on(out.getvalue())
        ok = res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED
        return np.array(res.x, dtype=float), bool(ok), str(res.info.status), int(res.info.iter)


class OSQPFreshSolver(OSQPSolver):
    """The paper's setup as a reference: OSQP at its default settings, the QP built afresh
    and solved cold at every step (no warm start, no persistent workspace)."""

    def setup(self, H, A):
        import osqp

        self._osqp = osqp
        self._H = sp.triu(sp.csc_matrix(H), format="csc")
        self._A = sp.csc_matrix(A)

    def reset(self):
        pass

    def warm_start(self, x):
        pass

    def solve(self, q, l, u):
        solver = self._osqp.OSQP()
        solver.setup(self._H, q, self._A, l, u, verbose=False)
        with contextlib.redirect_stdout(io.StringIO()) as out:
            res = solver.solve(raise_error=False)
        _pass_on(out.getvalue())
        ok = res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED
        return np.array(res.x, dtype=float), bool(ok), str(res.info.status), int(res.info.iter)


_OSQP_CHATTER = "Polishing not needed - no active set detected at optimal point"


def _pass_on(text):
    """Print what OSQP wrote except its unguarded polishing note (osqp/osqp#785)."""
    rest = "".join(line for line in text.splitlines(keepends=True) if not line.startswith(_OSQP_CHATTER))
    if rest:
        sys.stdout.write(rest)


_DAQP_EXIT = {1: "solved", 2: "solved (soft constraints violated)", -1: "primal infeasible",
              -2: "cycling", -3: "unbounded", -4: "maximum iterations reached",
              -5: "nonconvex", -6: "initial point infeasible"}


class DAQPSolver:
    """DAQP backend (dual active set, exact up to round-off): a persistent ``daqp.Model``.

    ``daqp`` is imported on setup, so it is needed only when this backend is chosen.
    """

    uses_primal_guess = False

    def __init__(self, settings):
        self.settings = settings
        self._model = None

    def setup(self, H, A):
        import daqp

        self._daqp = daqp
        self._H = np.ascontiguousarray(H, dtype=float)
        self._A = np.ascontiguousarray(A, dtype=float)
        self._new_model()

    def _new_model(self):
        m, n = self._A.shape
        self._model = self._daqp.Model()
        flag, _ = self._model.setup(self._H, np.zeros(n), self._A, np.full(m, 1e30), np.full(m, -1e30))
        if flag < 0:
            raise RuntimeError(f"DAQP setup failed (exit flag {flag})")
        self._model.settings = {"iter_limit": self.settings.max_iter}

    def reset(self):
        """Forget the working set: a fresh model, so a reset controller's solves equal a fresh
        one's bit for bit (DAQP is exact from any starting working set, but its round-off is
        not). A failed solve is also retried once on a fresh model."""
        if self._model is not None:
            self._new_model()

    def warm_start(self, x):
        """DAQP warm-starts from its previous active set; a primal guess is not used."""

    def solve(self, q, l, u):
        # DAQP wants finite bounds; 1e30 is its "no bound".
        l = np.maximum(np.asarray(l, dtype=float), -1e30)
        u = np.minimum(np.asarray(u, dtype=float), 1e30)
        flag = self._model.update(f=np.asarray(q, dtype=float), bupper=u, blower=l)
        if flag < 0:
            return np.full(self._A.shape[1], np.nan), False, f"update failed (exit flag {flag})", 0
        x, _, exitflag, info = self._model.solve()
        if exitflag != 1 and exitflag != -1:  # not infeasible: retry once from scratch
            self._new_model()
            self._model.update(f=np.asarray(q, dtype=float), bupper=u, blower=l)
            x, _, exitflag, info = self._model.solve()
        ok = exitflag == 1
        text = _DAQP_EXIT.get(int(exitflag), f"exit flag {exitflag}")
        return np.array(x, dtype=float), ok, text, int(info["iterations"])


SOLVERS = {"daqp": DAQPSolver, "osqp": OSQPSolver, "osqp-fresh": OSQPFreshSolver}
"""QP backends by name; each takes an :class:`MPCSettings` and follows :class:`QPSolver`."""
