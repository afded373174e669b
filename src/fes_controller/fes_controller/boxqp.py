"""Dense box-constrained convex QP by a warm-started primal-dual active set method (pure numpy).

Solves ``min 0.5 x' H x + g' x  s.t.  lb <= x <= ub`` with H symmetric positive definite, as in
Hintermueller, Ito and Kunisch (2002), "The primal-dual active set strategy as a semismooth
Newton method", SIAM J. Optim. 13(3). Each iteration fixes the predicted active bounds, solves
the equality-constrained problem on the free variables by Cholesky, and updates the sets from
the sign of the gradient. Warm-started with the previous sample's active set it typically ends
in 1-3 iterations. The result is verified against the KKT conditions; a caller falls back to a
general QP solver when ``success`` is False (no convergence within ``max_iter``).
"""

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

FREE, LOWER, UPPER = 0, 1, 2


def solve_box_qp(hess, grad, lb, ub, active=None, max_iter=30, tol=1e-9):
    """Solve the box QP; returns (x, success, iterations, active).

    Parameters
    ----------
    hess : ndarray (n, n)
        Symmetric positive definite Hessian.
    grad : ndarray (n,)
        Linear term.
    lb, ub : ndarray (n,)
        Bounds with lb <= ub.
    active : ndarray of int (n,), optional
        Initial guess of the active set (FREE, LOWER, UPPER per variable).
    max_iter : int
        Maximum active-set iterations.
    tol : float
        Tolerance of the KKT check (primal feasibility and multiplier signs).

    Returns
    -------
    tuple
        ``x`` (n,), ``success`` (bool: KKT conditions hold), ``iterations`` (int) and the
        final ``active`` set (n,) to warm-start the next call.
    """
    n = grad.shape[0]
    state = np.zeros(n, dtype=np.int8) if active is None else np.asarray(active, np.int8).copy()
    scale = 1.0 / max(float(np.trace(hess)) / n, 1e-300)
    x = np.empty(n)
    for it in range(1, max_iter + 1):
        free = np.flatnonzero(state == FREE)
        fixed = np.flatnonzero(state != FREE)
        x[fixed] = np.where(state[fixed] == LOWER, lb[fixed], ub[fixed])
        if free.size:
            rhs = -grad[free]
            if fixed.size:
                rhs -= hess[np.ix_(free, fixed)] @ x[fixed]
            # LAPACK Cholesky directly (scipy.linalg's wrappers cost more than the
            # factorisation at this size).
            factor, info = dpotrf(hess[np.ix_(free, free)], lower=0, clean=0, overwrite_a=1)
            if info != 0:
                return x, False, it, state
            solution, info = dpotrs(factor, rhs, lower=0, overwrite_b=1)
            if info != 0:
                return x, False, it, state
            x[free] = solution
        gradient = hess @ x + grad
        gradient[free] = 0.0
        trial = x - scale * gradient
        new_state = np.where(trial <= lb, LOWER, np.where(trial >= ub, UPPER, FREE))
        if np.array_equal(new_state, state):
            ok = (np.all(x[free] >= lb[free] - tol) and np.all(x[free] <= ub[free] + tol)
                  and np.all(gradient[state == LOWER] >= -tol)
                  and np.all(gradient[state == UPPER] <= tol))
            return np.clip(x, lb, ub), bool(ok), it, state
        state = new_state.astype(np.int8)
    return np.clip(x, lb, ub), False, max_iter, state
