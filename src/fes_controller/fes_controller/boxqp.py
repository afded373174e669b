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
from scipy.linalg import cho_factor, cho_solve, LinAlgError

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
    scale = 1.0 / max(float(np.mean(np.diag(hess))), 1e-300)
    x = np.empty(n)
    for it in range(1, max_iter + 1):
        low = state == LOWER
        up = state == UPPER
        free = ~(low | up)
        x[low] = lb[low]
        x[up] = ub[up]
        fixed = ~free
        if np.any(free):
            rhs = -grad[free]
            if np.any(fixed):
                rhs -= hess[np.ix_(free, fixed)] @ x[fixed]
            try:
                x[free] = cho_solve(cho_factor(hess[np.ix_(free, free)], check_finite=False),
                                    rhs, check_finite=False)
            except (LinAlgError, ValueError):
                return x, False, it, state
        gradient = hess @ x + grad
        gradient[free] = 0.0
        trial = x - scale * gradient
        new_state = np.zeros(n, dtype=np.int8)
        new_state[trial <= lb] = LOWER
        new_state[trial >= ub] = UPPER
        if np.array_equal(new_state, state):
            ok = (np.all(x[free] >= lb[free] - tol) and np.all(x[free] <= ub[free] + tol)
                  and np.all(gradient[low] >= -tol) and np.all(gradient[up] <= tol))
            return np.clip(x, lb, ub), bool(ok), it, state
        state = new_state
    return np.clip(x, lb, ub), False, max_iter, state
