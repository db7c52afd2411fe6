"""Solver benchmark: the 4-camera lab (~100 presses) and a 16-camera grid (~2,000 presses).

For each problem, in the same run: pixart's Levenberg-Marquardt (analytic Jacobians, Schur
complement on board poses), ``scipy.optimize.least_squares`` (trf, finite-difference Jacobian with
the sparsity pattern of the layout, ``x_scale='jac'``) on the SAME residual function, the same
given OUR analytic Jacobian as a sparse matrix (trf with ``tr_solver='lsmr'``; on the lab also
MINPACK's dense ``lm``), and, when
``pyceres`` is importable, Ceres (sparse Schur, Python cost functions with analytic Jacobians, one
per camera and press) on the same model. Prints absolute times (process CPU seconds: the machine
may be shared) and final costs and the ratios.

    .venv/bin/python -m bench solve            # default sizes, 1-3 minutes
    .venv/bin/python -c "import bench.bench_solve as b; b.pure_noise_rejections()"

It ends with the pure-noise rejection counts: points flagged at 5 sigma on data without outliers,
by the solver's studentized test and by the raw-norm rule it replaced.
    PIXART_BENCH_SCIPY_NFEV=200 PIXART_BENCH_CERES_SECONDS=600 .venv/bin/python -m bench solve

The baselines are capped (scipy: 300 evaluations on the lab, 30 on the grid, dense lm 100; Ceres:
30 s on the grid), which the output says when it happens.
"""

from __future__ import annotations

import os
import time

import numpy as np

# caps of the baselines (neither converges in reasonable time at tight tolerances)
SCIPY_NFEV_LAB = int(os.environ.get("PIXART_BENCH_SCIPY_NFEV_LAB", "300"))
SCIPY_NFEV_GRID = int(os.environ.get("PIXART_BENCH_SCIPY_NFEV", "30"))
SCIPY_NFEV_LM = int(os.environ.get("PIXART_BENCH_SCIPY_NFEV_LM", "100"))
CERES_SECONDS_GRID = float(os.environ.get("PIXART_BENCH_CERES_SECONDS", "30"))


def _problems():
    from pixart_cli.testing.synthetic import lab_problem

    lab = lab_problem(100, seed=0, n_side=2, spacing=1.0)
    grid = lab_problem(2000, seed=0, n_side=4, spacing=0.8)
    return [("lab 4 cameras", lab, SCIPY_NFEV_LAB, None),
            ("grid 16 cameras", grid, SCIPY_NFEV_GRID, CERES_SECONDS_GRID)]


def _copy(prob):
    import copy

    return copy.deepcopy(prob)


def run_ours(prob):
    from pixart_cli.solver import SolveOptions, solve

    t = time.process_time()
    sol = solve(prob, SolveOptions(outlier_rejection=False, compute_covariance=False))
    t_solve = time.process_time() - t
    return sol, t_solve


def run_scipy(prob, max_nfev):
    import scipy.optimize
    import scipy.sparse as sp

    from pixart_cli.solver.layout import Layout
    from pixart_cli.solver.residuals import residual_vector

    lay = Layout(prob)
    st0 = lay.initial_state()
    F = lay.n_global
    seq_off = [F]
    for k, d in zip(lay.seq_nfree, lay.seq_dof, strict=True):
        seq_off.append(seq_off[-1] + k * d)
    n = seq_off[-1]

    def unpack(x):
        db = []
        for s, (k, d) in enumerate(zip(lay.seq_nfree, lay.seq_dof, strict=True)):
            db.append(x[seq_off[s]:seq_off[s] + k * d].reshape(k, d) if d else None)
        return x[:F], db

    def fun(x):
        dg, db = unpack(x)
        return residual_vector(lay, lay.retract(st0, dg, db))

    rows, cols = [], []
    r0 = 0
    for b, bi in enumerate(lay.blocks):
        blk = prob.blocks[b]
        m = len(blk.frame)
        d = lay.seq_dof[blk.seq]
        for i in range(m):
            rr = [r0 + 2 * i, r0 + 2 * i + 1]
            cc = list(bi.gcols)
            if d and bi.bidx[i] >= 0:
                cc += list(seq_off[blk.seq] + bi.bidx[i] * d + np.arange(d))
            for r in rr:
                rows += [r] * len(cc)
                cols += cc
        r0 += 2 * m
    n_res = len(fun(np.zeros(n)))
    sparsity = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_res, n)).tocsr()
    t = time.process_time()
    res = scipy.optimize.least_squares(fun, np.zeros(n), jac_sparsity=sparsity, method="trf",
                                       x_scale="jac", ftol=1e-10, xtol=1e-10, gtol=1e-10,
                                       max_nfev=max_nfev)
    return res, time.process_time() - t


class AnalyticResiduals:
    """Our residuals and OUR analytic Jacobian as functions of one flat vector ``x`` (the step
    from the start, as :func:`run_scipy`'s finite-difference version uses), for
    ``scipy.optimize.least_squares``: ``fun(x)`` the whitened residual vector (points of every
    block, then the priors) and ``jac(x)`` the sparse (CSR) Jacobian d fun / d x.

    The solver's Jacobians are with respect to a perturbation at the current state
    (``R <- Exp(d) R``); with ``R = Exp(x_r) R_0`` a change of ``x_r`` is the perturbation
    ``J_l(x_r) dx_r`` (SO(3) left Jacobian), so the rotation columns are multiplied by it.
    Translations, intrinsics and planar [x, y, theta] are additive. The sparsity structure is
    fixed; each call fills its data."""

    def __init__(self, prob):
        import scipy.sparse as sp

        from pixart_cli.solver.layout import Layout

        self.sp = sp
        self.lay = lay = Layout(prob)
        self.st0 = lay.initial_state()
        F = lay.n_global
        off = [F]
        for k, d in zip(lay.seq_nfree, lay.seq_dof, strict=True):
            off.append(off[-1] + k * d)
        self.F, self.off, self.n = F, off, off[-1]
        rows, cols = [], []
        r0 = 0
        for b, bi in enumerate(lay.blocks):
            blk = prob.blocks[b]
            m = len(blk.frame)
            rr = r0 + np.arange(2 * m).reshape(m, 2)
            nb = len(bi.gcols)
            rows.append(np.broadcast_to(rr[:, :, None], (m, 2, nb)).ravel())
            cols.append(np.broadcast_to(bi.gcols[None, None, :], (m, 2, nb)).ravel())
            d = lay.seq_dof[blk.seq]
            if d:
                fc = off[blk.seq] + np.maximum(bi.bidx, 0)[:, None] * d + np.arange(d)   # (m, d)
                rows.append(np.broadcast_to(rr[:, :, None], (m, 2, d)).ravel())
                cols.append(np.broadcast_to(fc[:, None, :], (m, 2, d)).ravel())
            r0 += 2 * m
        self.n_point_rows = r0
        from pixart_cli.solver.residuals import evaluate_priors
        npr = len(evaluate_priors(lay, self.st0, jac=False).r)
        if npr:   # priors: dense rows over the global columns
            rows.append(np.repeat(r0 + np.arange(npr), F))
            cols.append(np.tile(np.arange(F), npr))
        self.m = r0 + npr
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        # the CSR order of the data, once
        order = sp.csr_matrix((np.arange(1, len(rows_a) + 1, dtype=float), (rows_a, cols_a)),
                              shape=(self.m, self.n))
        self.perm = order.data.astype(np.int64) - 1
        self.indices, self.indptr = order.indices, order.indptr
        # rotation columns (first of 3) of the free global poses and 6-DoF board frames
        rot = [o + 3 for o in lay.pose_offset if o >= 0]
        for s, (k, d) in enumerate(zip(lay.seq_nfree, lay.seq_dof, strict=True)):
            if d == 6:
                rot += list(off[s] + 6 * np.arange(k) + 3)
        self.rot = np.array(rot, dtype=np.int64)
        self._cache = None

    def state(self, x):
        lay = self.lay
        db = []
        for s, (k, d) in enumerate(zip(lay.seq_nfree, lay.seq_dof, strict=True)):
            db.append(x[self.off[s]:self.off[s] + k * d].reshape(k, d) if d else None)
        return lay.retract(self.st0, x[:self.F], db)

    def _evaluate(self, x, jac):
        from pixart_cli.solver.residuals import evaluate_blocks, evaluate_priors
        st = self.state(x)
        evals, _ = evaluate_blocks(self.lay, st, jac)
        pr = evaluate_priors(self.lay, st, jac)
        return evals, pr

    def fun(self, x):
        evals, pr = self._evaluate(x, False)
        return np.concatenate([e.r.ravel() for e in evals] + [pr.r])

    def jac(self, x):
        from pixart_cli.geometry import so3_left_jacobian
        evals, pr = self._evaluate(x, True)
        parts = []
        for e in evals:
            parts.append(e.Jg.ravel())
            if e.Js is not None:
                parts.append(e.Js.ravel())
        if pr.J is not None and len(pr.r):
            parts.append(pr.J.ravel())
        data = np.concatenate(parts)[self.perm]
        J = self.sp.csr_matrix((data, self.indices, self.indptr), shape=(self.m, self.n))
        if not len(self.rot):
            return J
        # d perturbation / d x: identity but J_l(x_r) on each rotation triple
        Jl = so3_left_jacobian(x[self.rot[:, None] + np.arange(3)])               # (R, 3, 3)
        r_idx = np.broadcast_to((self.rot[:, None] + np.arange(3))[:, :, None], Jl.shape)
        c_idx = np.broadcast_to((self.rot[:, None] + np.arange(3))[:, None, :], Jl.shape)
        keep = np.ones(self.n, dtype=bool)
        keep[(self.rot[:, None] + np.arange(3)).ravel()] = False
        eye = np.flatnonzero(keep)
        D = self.sp.csr_matrix((np.concatenate([np.ones(len(eye)), Jl.ravel()]),
                                (np.concatenate([eye, r_idx.ravel()]),
                                 np.concatenate([eye, c_idx.ravel()]))), shape=(self.n, self.n))
        return (J @ D).tocsr()


def run_scipy_analytic(prob, max_nfev, method="trf"):
    """``scipy.optimize.least_squares`` given our residuals and analytic sparse Jacobian
    (:class:`AnalyticResiduals`), ``x_scale='jac'``, tolerances 1e-10: ``trf`` with
    ``tr_solver='lsmr'`` (sparse), or ``lm`` (MINPACK, dense Jacobian: small problems only).
    Returns (result, seconds, final cost of our solver's definition at scipy's x)."""
    import scipy.optimize

    ar = AnalyticResiduals(prob)
    x0 = np.zeros(ar.n)
    t = time.process_time()
    if method == "lm":
        res = scipy.optimize.least_squares(ar.fun, x0, jac=lambda x: ar.jac(x).toarray(),
                                           method="lm", x_scale="jac", ftol=1e-10, xtol=1e-10,
                                           gtol=1e-10, max_nfev=max_nfev)
    else:
        res = scipy.optimize.least_squares(ar.fun, x0, jac=ar.jac, method="trf",
                                           tr_solver="lsmr", x_scale="jac", ftol=1e-10,
                                           xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    return res, time.process_time() - t


def run_ceres(prob, max_seconds=None):
    """Ceres on the same model: parameters per camera (intrinsics), per camera pose and per board
    pose as [t, rotation vector]; one Python cost function per (camera, press) with analytic
    Jacobians. Only the synthetic chain [camera^-1, board] is supported."""
    import pyceres

    from pixart_cli import cameras
    from pixart_cli.geometry import T_to_rt, rotvec_to_matrix, skew, so3_left_jacobian
    from pixart_cli.solver.layout import Layout

    lay = Layout(prob)
    st = lay.initial_state()
    cam_params = [v.copy() for v in st.values]
    pose_params = [T_to_rt(T).copy() for T in st.T]
    board_params = [T_to_rt(T).copy() for T in st.seqT[0]]

    class Cost(pyceres.CostFunction):
        def __init__(self, model, X, uv, sigma):
            super().__init__()
            self.model, self.X, self.uv, self.inv_s = model, X, uv, 1.0 / sigma
            self.set_num_residuals(2 * len(X))
            self.set_parameter_block_sizes([model.n_params, 6, 6])

        def Evaluate(self, parameters, residuals, jacobians):   # noqa: N802 (Ceres' name)
            v, pc, pb = parameters
            Rc, tc = rotvec_to_matrix(pc[3:]), pc[:3]
            Rb, tb = rotvec_to_matrix(pb[3:]), pb[:3]
            Xw = self.X @ Rb.T + tb
            Xc = (Xw - tc) @ Rc
            uv, ok, JX, Jp = self.model.project_jacobian(v, Xc)
            r = (self.uv - uv) * self.inv_s[:, None]
            residuals[:] = r.ravel()
            if jacobians is not None:
                s = -self.inv_s[:, None, None]
                if jacobians[0] is not None:
                    jacobians[0][:] = (Jp * s).reshape(-1)
                JXs = JX * s
                if jacobians[1] is not None:
                    # X_c = Rc^T (Xw - tc): d/dtc = -Rc^T; left perturbation of Rc then J_l
                    J = np.zeros((len(Xc), 3, 6))
                    J[:, :, :3] = -Rc.T
                    J[:, :, 3:] = Rc.T @ skew(Xw - tc) @ so3_left_jacobian(pc[3:])
                    jacobians[1][:] = (JXs @ J).reshape(-1)
                if jacobians[2] is not None:
                    J = np.zeros((len(Xc), 3, 6))
                    J[:, :, :3] = Rc.T
                    J[:, :, 3:] = -Rc.T @ skew(self.X @ Rb.T) @ so3_left_jacobian(pb[3:])
                    jacobians[2][:] = (JXs @ J).reshape(-1)
            return True

    problem = pyceres.Problem()
    costs = []
    for b, blk in enumerate(prob.blocks):
        model = cameras.get(prob.cameras[blk.camera].model)
        used = lay.blocks[b].used
        for k in np.unique(blk.frame[used]):
            m = used & (blk.frame == k)
            cost = Cost(model, blk.X[m], blk.uv[m], blk.sigma[m])
            costs.append(cost)
            problem.add_residual_block(cost, None, [cam_params[blk.camera],
                                                    pose_params[blk.chain[0].index],
                                                    board_params[k]])
    for c, cam in enumerate(prob.cameras):
        fixed = np.flatnonzero(cam.fixed)
        if len(fixed) == len(cam.values):
            problem.set_parameter_block_constant(cam_params[c])
        elif len(fixed):
            problem.set_manifold(cam_params[c],
                                 pyceres.SubsetManifold(len(cam.values), fixed.tolist()))
        lo, hi = cameras.get(cam.model).bounds()
        for j in range(len(cam.values)):
            if j not in fixed:
                if np.isfinite(lo[j]):
                    problem.set_parameter_lower_bound(cam_params[c], j, float(lo[j]))
                if np.isfinite(hi[j]):
                    problem.set_parameter_upper_bound(cam_params[c], j, float(hi[j]))
    for i, p in enumerate(prob.poses):
        if p.constant:
            problem.set_parameter_block_constant(pose_params[i])
    options = pyceres.SolverOptions()
    options.linear_solver_type = pyceres.LinearSolverType.SPARSE_SCHUR
    options.minimizer_progress_to_stdout = False
    options.function_tolerance = 1e-10
    options.parameter_tolerance = 1e-10
    options.gradient_tolerance = 1e-10
    options.max_num_iterations = 200
    options.num_threads = 1
    if max_seconds is not None:
        options.max_solver_time_in_seconds = max_seconds
    summary = pyceres.SolverSummary()
    t = time.process_time()
    pyceres.solve(options, problem, summary)
    return summary, time.process_time() - t


def pure_noise_rejections(n_seeds: int = 5) -> None:
    """Points flagged as outliers at the default 5 sigma on pure Gaussian noise (no outliers):
    by the solver (studentized residuals) and, at the same least-squares fits, by the rule it
    replaced (raw whitened norm over 5 x median / Rayleigh median)."""
    from pixart_cli.solver import SolveOptions, solve
    from pixart_cli.testing.synthetic import lab_problem

    rayleigh = float(np.sqrt(2.0 * np.log(2.0)))
    print(f"pure Gaussian noise (0.15 px), {n_seeds} seeds each: points flagged at 5 sigma")
    for name, kw in (("lab 4 cameras", dict(n_presses=100, n_side=2, spacing=1.0)),
                     ("lab 4 cameras, sparse", dict(n_presses=150, n_side=2, spacing=1.8)),
                     ("grid 16 cameras", dict(n_presses=400, n_side=4, spacing=0.8))):
        pts = new = old = 0
        for seed in range(n_seeds):
            prob, _ = lab_problem(seed=700 + seed, **kw)
            sol = solve(prob, SolveOptions(compute_covariance=False))
            pts += sum(int(v.sum()) for v in sol.valid)
            new += sol.n_outliers
            ls, _ = lab_problem(seed=700 + seed, **kw)
            ref = solve(ls, SolveOptions(outlier_rejection=False, compute_covariance=False))
            norms = np.concatenate([np.linalg.norm(r / b.sigma[:, None], axis=1)[v] for r, v, b
                                    in zip(ref.residuals, ref.valid, ls.blocks, strict=True)])
            old += int(np.sum(norms > 5.0 * np.median(norms) / rayleigh))
        print(f"  {name:22s} {pts:7d} points: studentized {new:3d}, raw-norm rule {old:3d}",
              flush=True)


def main() -> None:
    from pixart_cli.testing.synthetic import lab_problem

    try:
        import pyceres  # noqa: F401
        have_ceres = True
    except ImportError:
        have_ceres = False
    run_ours(lab_problem(20, seed=99)[0])        # warm-up: imports and caches out of the timing
    print("same residuals (whitened, linear loss), same start; tolerances 1e-10; one BLAS thread; "
          "time = process CPU seconds")
    print(f"{'problem':16s} {'solver':26s} {'points':>6s} {'press':>5s} {'time s':>8s} "
          f"{'iters':>5s} {'final cost':>14s} {'t/t_ours':>8s} {'cost/ours':>10s}")

    def row(name, solver, npts, K, t, it, cost, t0, c0, note):
        print(f"{name:16s} {solver:26s} {npts:6d} {K:5d} {t:8.3f} {it:5d} {cost:14.6f} "
              f"{t / t0:8.1f} {cost / c0:10.7f}  {note}", flush=True)

    for name, (prob, _truth), nfev, ceres_s in _problems():
        npts = sum(len(b.frame) for b in prob.blocks)
        K = len(prob.sequences[0].T)
        sol, t0 = run_ours(_copy(prob))
        c0 = sol.final_cost
        row(name, "pixart LM + Schur", npts, K, t0, sol.iterations, c0, t0, c0, sol.status)
        res, t_sp = run_scipy(_copy(prob), nfev)
        note = f"status {res.status}" + (f" (capped at {nfev} evaluations)" if res.nfev >= nfev
                                         else "")
        row(name, "scipy trf fd+sparsity", npts, K, t_sp, res.nfev, res.cost, t0, c0, note)
        for method, label, cap in (("trf", "scipy trf lsmr, our jac", nfev),
                                   ("lm", "scipy lm (dense), our jac", SCIPY_NFEV_LM)):
            if method == "lm" and name != "lab 4 cameras":
                continue          # MINPACK's dense QR of a (2 M, 6 K) matrix: the lab only
            res, t_sp = run_scipy_analytic(_copy(prob), cap, method)
            capped = res.nfev >= cap
            note = f"status {res.status}" + (f" (capped at {cap} evaluations)" if capped else "")
            row(name, label, npts, K, t_sp, res.nfev, res.cost, t0, c0, note)
        if have_ceres:
            summary, t_c = run_ceres(_copy(prob), ceres_s)
            it = summary.num_successful_steps + summary.num_unsuccessful_steps
            cap = f" (capped at {ceres_s:g} s)" if ceres_s is not None else ""
            row(name, "ceres sparse-schur (py)", npts, K, t_c, it, summary.final_cost, t0, c0,
                f"{summary.termination_type.name}{cap}; Python cost functions")
    print("scipy: iters = function evaluations (fd: each Jacobian costs ~40 more by finite "
          "differences; 'our jac': scipy given pixart's analytic sparse Jacobian, one per "
          "iteration); ceres: iterations; pixart: LM iterations")
    pure_noise_rejections()
