/* crazympc: the structured QP glue around HPIPM (see ocp_sqp.h): create and free, the preparation
 * (linearise, load the QP), the feedback (fix x0, solve) and the full step with the RTI correction. */

void cmpc_free(void *handle);

/* HPIPM's dimensions, QP and solution of the problem. */
static void cmpc_create_qp(cmpc_t *m) {
  int nx[CMPC_N + 1], nu[CMPC_N + 1], nbx[CMPC_N + 1], nbu[CMPC_N + 1], ng[CMPC_N + 1], ns[CMPC_N + 1];
  for (int k = 0; k <= CMPC_N; ++k) {
    nx[k] = CMPC_NX; nu[k] = k < CMPC_N ? CMPC_NU : 0; nbx[k] = cmpc_nbx(k); nbu[k] = nu[k];
    ng[k] = cmpc_ng(k); ns[k] = cmpc_ns(k);
  }
  m->mem_dim = malloc(d_ocp_qp_dim_memsize(CMPC_N));
  d_ocp_qp_dim_create(CMPC_N, &m->dim, m->mem_dim);
  for (int k = 0; k <= CMPC_N; ++k) {
    d_ocp_qp_dim_set_nx(k, nx[k], &m->dim);
    d_ocp_qp_dim_set_nu(k, nu[k], &m->dim);
    d_ocp_qp_dim_set_nbx(k, nbx[k], &m->dim);
    d_ocp_qp_dim_set_nbu(k, nu[k], &m->dim);
    d_ocp_qp_dim_set_ng(k, ng[k], &m->dim);
#if CMPC_HPIPM_SPLIT_SOFT /* HPIPM >= 0.1.3 counts soft constraints per kind */
    if (ns[k] > 0) {
      d_ocp_qp_dim_set_nsbx(k, k == 0 ? 0 : CMPC_NBX, &m->dim);
      d_ocp_qp_dim_set_nsg(k, ng[k], &m->dim);
    }
#else
    d_ocp_qp_dim_set_ns(k, ns[k], &m->dim);
#endif
  }
  d_ocp_qp_dim_set_nbxe(0, CMPC_NX, &m->dim); /* x0 is fixed: equality bounds, not a pair of inequalities */
  m->mem_qp = malloc(d_ocp_qp_memsize(&m->dim));
  d_ocp_qp_create(&m->dim, &m->qp, m->mem_qp);
  m->mem_sol = malloc(d_ocp_qp_sol_memsize(&m->dim));
  d_ocp_qp_sol_create(&m->dim, &m->sol, m->mem_sol);
}

/* HPIPM's partial condensing to n2 stages (0 < n2 < CMPC_N; otherwise none): the condensed QP's
 * dimensions, QP, solution and the condensing's settings and workspace. */
static void cmpc_create_cond(cmpc_t *m, int n2) {
  m->n2 = n2 > 0 && n2 < CMPC_N ? n2 : 0;
  m->ipm_dim = &m->dim;
  if (!m->n2) return;
  d_part_cond_qp_compute_block_size(CMPC_N, m->n2, m->block);
  m->mem_pdim = malloc(d_ocp_qp_dim_memsize(m->n2));
  d_ocp_qp_dim_create(m->n2, &m->pdim, m->mem_pdim);
  d_part_cond_qp_compute_dim(&m->dim, m->block, &m->pdim);
  m->mem_pc_arg = malloc(d_part_cond_qp_arg_memsize(m->n2));
  d_part_cond_qp_arg_create(m->n2, &m->pc_arg, m->mem_pc_arg);
  d_part_cond_qp_arg_set_default(&m->pc_arg);
  d_part_cond_qp_arg_set_ric_alg(CMPC_EXACT_HESSIAN ? 0 : 1, &m->pc_arg); /* as the IPM's (below) */
  d_part_cond_qp_arg_set_comp_dual_sol_eq(1, &m->pc_arg);
  d_part_cond_qp_arg_set_comp_dual_sol_ineq(1, &m->pc_arg);
  m->mem_pc_ws = malloc(d_part_cond_qp_ws_memsize(&m->dim, m->block, &m->pdim, &m->pc_arg));
  d_part_cond_qp_ws_create(&m->dim, m->block, &m->pdim, &m->pc_arg, &m->pc_ws, m->mem_pc_ws);
  m->mem_pqp = malloc(d_ocp_qp_memsize(&m->pdim));
  d_ocp_qp_create(&m->pdim, &m->pqp, m->mem_pqp);
  m->mem_psol = malloc(d_ocp_qp_sol_memsize(&m->pdim));
  d_ocp_qp_sol_create(&m->pdim, &m->psol, m->mem_psol);
  m->ipm_dim = &m->pdim;
  m->cond_stale = 1;
}

/* Solve the loaded QP into m->sol with the interior-point settings in use (through the condensed
 * QP when partially condensing: its matrices condensed again only after they changed). */
static void cmpc_hpipm_solve(cmpc_t *m) {
  if (!m->n2) {
    d_ocp_qp_ipm_solve(&m->qp, &m->sol, m->arg, m->ws);
    return;
  }
  if (m->cond_stale) d_part_cond_qp_cond(&m->qp, &m->pqp, &m->pc_arg, &m->pc_ws);
  else d_part_cond_qp_cond_rhs(&m->qp, &m->pqp, &m->pc_arg, &m->pc_ws);
  m->cond_stale = 0;
  d_ocp_qp_ipm_solve(&m->pqp, &m->psol, m->arg, m->ws);
#if CMPC_HPIPM_EXPAND_WITH_QP /* the older HPIPM (acados') also takes the condensed QP */
  d_part_cond_qp_expand_sol(&m->qp, &m->pqp, &m->psol, &m->sol, &m->pc_arg, &m->pc_ws);
#else
  d_part_cond_qp_expand_sol(&m->qp, &m->psol, &m->sol, &m->pc_arg, &m->pc_ws);
#endif
}

/* The two interior-point settings and workspaces: [0] the configured preset, [1] the second one. */
static void cmpc_create_ipm(cmpc_t *m, double qp_tol, int qp_iter_max, int mode, int warm_start, int endgame_mode,
                            double mu0) {
  int modes[2] = {mode, endgame_mode};
  /* The second preset (the SQP endgame, and the retry of a QP the first does not solve) gets a larger
     iteration budget: max(2 qp_iter_max, 50). */
  int iter_max[2] = {qp_iter_max, 2 * qp_iter_max > 50 ? 2 * qp_iter_max : 50};
  for (int i = 0; i < 2; ++i) {
    struct d_ocp_qp_ipm_arg *arg = &m->args[i];
    m->mem_arg[i] = malloc(d_ocp_qp_ipm_arg_memsize(m->ipm_dim));
    d_ocp_qp_ipm_arg_create(m->ipm_dim, arg, m->mem_arg[i]);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)modes[i], arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max[i], arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&qp_tol, arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&qp_tol, arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&qp_tol, arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&qp_tol, arg);
    d_ocp_qp_ipm_arg_set_warm_start(&warm_start, arg);
    if (mu0 > 0.0 && i == 0) d_ocp_qp_ipm_arg_set_mu0(&mu0, arg); /* the configured preset's only */
    int one = 1; /* the gap multipliers pi in every mode (speed_abs skips them by default): the exact
                   Hessian and the reported duals need them */
    d_ocp_qp_ipm_arg_set_comp_dual_sol_eq(&one, arg);
#if CMPC_EXACT_HESSIAN
    {
      /* The exact Hessian is indefinite stage by stage (positive definite only on the dynamics' null
         space near a solution): the classical Riccati recursion needs R + B' P B positive definite at
         each stage, the square-root one (the presets' choice) the whole stage Hessian. */
      int classical = 0;
      d_ocp_qp_ipm_arg_set_ric_alg(&classical, arg);
    }
#endif
    m->mem_ws[i] = malloc(d_ocp_qp_ipm_ws_memsize(m->ipm_dim, arg));
    d_ocp_qp_ipm_ws_create(m->ipm_dim, arg, &m->wss[i], m->mem_ws[i]);
  }
  m->arg = &m->args[0];
  m->ws = &m->wss[0];
}

/* The work of the generated functions: thread 0's and, with more threads, each other thread's. */
static void cmpc_create_work(cmpc_t *m, int threads) {
  /* Work sizes: the largest over every generated function the glue calls. */
  casadi_int sz[4] = {0, 0, 0, 0};
#if CMPC_IRK
  cmpc_irk_grow_work(sz);
#else
  cmpc_grow_work(sz, stage_qp_work);
  cmpc_grow_work(sz, first_check_work);
#endif
  cmpc_grow_work(sz, term_qp_work);
  casadi_int sz_arg = sz[0], sz_res = sz[1], sz_iw = sz[2], sz_w = sz[3];
  m->sarg = (const casadi_real **)malloc(sizeof(casadi_real *) * (sz_arg + 1));
  m->sres = (casadi_real **)malloc(sizeof(casadi_real *) * (sz_res + 1));
  m->iw = (casadi_int *)malloc(sizeof(casadi_int) * (sz_iw + 1));
  m->w = (casadi_real *)malloc(sizeof(casadi_real) * (sz_w + 1));
  m->threads = threads < 1 ? 1 : (threads > CMPC_MAX_THREADS ? CMPC_MAX_THREADS : threads);
  m->targ[0] = m->sarg; m->tres[0] = m->sres; m->tiw[0] = m->iw; m->tw[0] = m->w;
  for (int t = 1; t < m->threads; ++t) {
    m->targ[t] = (const casadi_real **)malloc(sizeof(casadi_real *) * (sz_arg + 1));
    m->tres[t] = (casadi_real **)malloc(sizeof(casadi_real *) * (sz_res + 1));
    m->tiw[t] = (casadi_int *)malloc(sizeof(casadi_int) * (sz_iw + 1));
    m->tw[t] = (casadi_real *)malloc(sizeof(casadi_real) * (sz_w + 1));
  }
}

/* Constant data: bound indices, slack penalties. */
static void cmpc_set_constants(cmpc_t *m) {
  for (int k = 0; k <= CMPC_N; ++k) {
    if (k < CMPC_N) {
      for (int i = 0; i < CMPC_NU; ++i) m->idx[i] = i;
      d_ocp_qp_set_idxbu(k, m->idx, &m->qp);
    }
    if (k == 0) {
      for (int i = 0; i < CMPC_NX; ++i) m->idx[i] = i;
    } else {
      for (int i = 0; i < CMPC_NBX; ++i) m->idx[i] = CMPC_IDXBX[i];
    }
    d_ocp_qp_set_idxbx(k, m->idx, &m->qp);
    if (k == 0) d_ocp_qp_set_idxbxe(0, m->idx, &m->qp);
    int nsk = cmpc_ns(k);
    if (nsk > 0) {
      int nbu = k < CMPC_N ? CMPC_NU : 0, first = nbu + (k == 0 ? CMPC_NX : 0);
      for (int i = 0; i < nsk; ++i) {
        m->idx[i] = first + i;
        m->Z[i] = 2.0 * CMPC_SOFT_L2;
        m->zlin[i] = CMPC_SOFT_L1;
        m->zero[i] = 0.0;
      }
      d_ocp_qp_set_idxs(k, m->idx, &m->qp);
      d_ocp_qp_set_Zl(k, m->Z, &m->qp);
      d_ocp_qp_set_Zu(k, m->Z, &m->qp);
      d_ocp_qp_set_zl(k, m->zlin, &m->qp);
      d_ocp_qp_set_zu(k, m->zlin, &m->qp);
      d_ocp_qp_set_lls(k, m->zero, &m->qp);
      d_ocp_qp_set_lus(k, m->zero, &m->qp);
    }
  }
}

void *cmpc_create(double qp_tol, int qp_iter_max, int mode, int warm_start, int threads, int endgame_mode, double mu0,
                  int n2) {
  cmpc_t *m = (cmpc_t *)calloc(1, sizeof(cmpc_t));
  if (!m) return NULL;
  cmpc_create_qp(m);
  cmpc_create_cond(m, n2);
  cmpc_create_ipm(m, qp_tol, qp_iter_max, mode, warm_start, endgame_mode, mu0);
  cmpc_create_work(m, threads);
  m->theta = 1.0;
#if CMPC_QP_RICCATI
  cmpc_rqp_init(&m->rqs);
#endif
#if CMPC_IRK
  if (cmpc_irk_alloc(m)) {
    cmpc_free(m);
    return NULL;
  }
#endif
  cmpc_set_constants(m);
  return m;
}

void cmpc_free(void *handle) {
  cmpc_t *m = (cmpc_t *)handle;
  if (!m) return;
  free(m->mem_dim); free(m->mem_qp); free(m->mem_sol);
  free(m->mem_pdim); free(m->mem_pqp); free(m->mem_psol); free(m->mem_pc_arg); free(m->mem_pc_ws);
  for (int i = 0; i < 2; ++i) { free(m->mem_arg[i]); free(m->mem_ws[i]); }
  free(m->sarg); free(m->sres); free(m->iw); free(m->w);
  for (int t = 1; t < m->threads; ++t) { free(m->targ[t]); free(m->tres[t]); free(m->tiw[t]); free(m->tw[t]); }
#if CMPC_IRK
  cmpc_irk_free(m);
#endif
  free(m);
}

/* Stage k's Hessian (the Gauss-Newton one plus theta times the curvature) into HPIPM's Q, S, R. */
static void cmpc_load_hessian(cmpc_t *m, int k) {
  const cmpc_stage_t *st = &m->stage[k];
  double H[CMPC_NZ * CMPC_NZ];
  for (int i = 0; i < CMPC_NZ * CMPC_NZ; ++i) H[i] = st->H[i];
#if CMPC_EXACT_HESSIAN
  for (int i = 0; i < CMPC_NZ * CMPC_NZ; ++i) H[i] += m->theta * st->Hc[i];
#endif
  for (int j = 0; j < CMPC_NX; ++j)
    for (int i = 0; i < CMPC_NX; ++i) m->Q[i + CMPC_NX * j] = H[i + CMPC_NZ * j];
  for (int j = 0; j < CMPC_NX; ++j)
    for (int i = 0; i < CMPC_NU; ++i) m->S[i + CMPC_NU * j] = H[CMPC_NX + i + CMPC_NZ * j];
  for (int j = 0; j < CMPC_NU; ++j)
    for (int i = 0; i < CMPC_NU; ++i) m->R[i + CMPC_NU * j] = H[CMPC_NX + i + CMPC_NZ * (CMPC_NX + j)];
  d_ocp_qp_set_Q(k, m->Q, &m->qp);
  d_ocp_qp_set_S(k, m->S, &m->qp);
  d_ocp_qp_set_R(k, m->R, &m->qp);
}

/* Stage k's linearisation into m->stage[k] (thread t's work). Returns 0, or 1 on a failure. */
static int cmpc_stage_eval(cmpc_t *m, int t, int k, const double *X, const double *U, const double *P, const double *LAM,
                           const double *LAMC) {
#if CMPC_IRK
  (void)LAM;
  (void)LAMC;
  return cmpc_irk_stage_eval(m, t, k, X, U, P);
#else
  const casadi_real **arg = m->targ[t];
  casadi_real **res = m->tres[t];
  cmpc_stage_t *st = &m->stage[k];
  const double *x = X + k * CMPC_NX, *u = U + k * CMPC_NU;
  arg[0] = x; arg[1] = u; arg[2] = X + (k + 1) * CMPC_NX; arg[3] = P + k * CMPC_NP; arg[4] = LAM + k * CMPC_NX;
#if CMPC_PATH_MULTIPLIERS
  arg[5] = LAMC + k * CMPC_NC;
#else
  (void)LAMC;
#endif
  res[0] = st->A; res[1] = st->B; res[2] = st->b; res[3] = st->H; res[4] = st->g;
  res[5] = st->C; res[6] = st->D; res[7] = st->c;
#if CMPC_EXACT_HESSIAN
  res[8] = st->Hc;
#endif
  return stage_qp(arg, res, m->tiw[t], m->tw[t], 0) != 0;
#endif
}

/* The nonlinear successor F(x, u) and the path constraints c(x, u) into m->xf, m->cf (thread 0's work). */
static int cmpc_successor(cmpc_t *m, const double *x, const double *u) {
#if CMPC_IRK
  return cmpc_irk_successor(m, x, u);
#else
  m->sarg[0] = x; m->sarg[1] = u;
  m->sres[0] = m->xf; m->sres[1] = m->cf;
  return first_check(m->sarg, m->sres, m->iw, m->w, 0) != 0;
#endif
}

/* Linearise around X (CMPC_N+1 x CMPC_NX), U (CMPC_N x CMPC_NU) with stage parameters P (CMPC_N x CMPC_NP) and PN (CMPC_NPN),
 * gap multipliers LAM (CMPC_N x CMPC_NX) and path-constraint multipliers LAMC (CMPC_N x CMPC_NC): the exact
 * Hessian's; a Gauss-Newton stage_qp ignores LAM, and only a CMPC_PATH_MULTIPLIERS build reads LAMC.
 * Returns 0, or 1 when a generated function fails (non-finite data is caught by HPIPM). */
/* The prepared QP into HPIPM's structure: the stages, the terminal cost (term_qp's, in m->Q and m->g,
 * loaded first: the stages' Hessians reuse m->Q), the bounds as deviations from X, U. */
static void cmpc_load_hpipm(cmpc_t *m, const double *X, const double *U) {
  const double *xN = X + CMPC_N * CMPC_NX;
  d_ocp_qp_set_Q(CMPC_N, m->Q, &m->qp);
  d_ocp_qp_set_q(CMPC_N, m->g, &m->qp);
  for (int i = 0; i < CMPC_NBX; ++i) { m->lo[i] = CMPC_XMIN[i] - xN[CMPC_IDXBX[i]]; m->hi[i] = CMPC_XMAX[i] - xN[CMPC_IDXBX[i]]; }
  d_ocp_qp_set_lbx(CMPC_N, m->lo, &m->qp);
  d_ocp_qp_set_ubx(CMPC_N, m->hi, &m->qp);
  for (int k = 0; k < CMPC_N; ++k) {
    const double *x = X + k * CMPC_NX, *u = U + k * CMPC_NU;
    cmpc_stage_t *st = &m->stage[k];
    cmpc_load_hessian(m, k);
    d_ocp_qp_set_A(k, st->A, &m->qp);
    d_ocp_qp_set_B(k, st->B, &m->qp);
    d_ocp_qp_set_b(k, st->b, &m->qp);
    d_ocp_qp_set_q(k, st->g, &m->qp);
    d_ocp_qp_set_r(k, st->g + CMPC_NX, &m->qp);
    for (int i = 0; i < CMPC_NU; ++i) { m->lo[i] = CMPC_UMIN[i] - u[i]; m->hi[i] = CMPC_UMAX[i] - u[i]; }
    d_ocp_qp_set_lbu(k, m->lo, &m->qp);
    d_ocp_qp_set_ubu(k, m->hi, &m->qp);
    if (k > 0) {
      for (int i = 0; i < CMPC_NBX; ++i) { m->lo[i] = CMPC_XMIN[i] - x[CMPC_IDXBX[i]]; m->hi[i] = CMPC_XMAX[i] - x[CMPC_IDXBX[i]]; }
      d_ocp_qp_set_lbx(k, m->lo, &m->qp);
      d_ocp_qp_set_ubx(k, m->hi, &m->qp);
    }
    if (CMPC_NC > 0) {
      d_ocp_qp_set_C(k, st->C, &m->qp);
      d_ocp_qp_set_D(k, st->D, &m->qp);
      for (int i = 0; i < CMPC_NC; ++i) { m->lo[i] = CMPC_CMIN[i] - st->c[i]; m->hi[i] = CMPC_CMAX[i] - st->c[i]; }
      d_ocp_qp_set_lg(k, m->lo, &m->qp);
      d_ocp_qp_set_ug(k, m->hi, &m->qp);
    }
  }
}

int cmpc_prepare(void *handle, const double *X, const double *U, const double *P, const double *PN, const double *LAM,
                 const double *LAMC) {
  cmpc_t *m = (cmpc_t *)handle;
  memcpy(m->xbar0, X, sizeof(double) * CMPC_NX);
  m->gapmax = 0.0;
  m->cond_stale = 1;
  /* The stage linearisations are independent: evaluated on m->threads threads (OpenMP, when the
     glue is compiled with it), then loaded into HPIPM in order. */
  int fail = 0;
#pragma omp parallel for num_threads(m->threads) if (m->threads > 1) schedule(static) reduction(| : fail)
  for (int k = 0; k < CMPC_N; ++k) {
#ifdef _OPENMP
    int t = omp_get_thread_num();
#else
    int t = 0;
#endif
    if (cmpc_stage_eval(m, t, k, X, U, P, LAM, LAMC)) fail = 1;
  }
  if (fail) return 1;
  for (int k = 0; k < CMPC_N; ++k) {
    const cmpc_stage_t *st = &m->stage[k];
    if (k == 0) memcpy(m->B0, st->B, sizeof(m->B0));
    for (int i = 0; i < CMPC_NX; ++i) {
      double a = st->b[i] < 0 ? -st->b[i] : st->b[i];
      if (!(a <= m->gapmax)) m->gapmax = a; /* also catches NaN */
    }
  }
  const double *xN = X + CMPC_N * CMPC_NX;
  m->sarg[0] = xN; m->sarg[1] = PN;
  m->sres[0] = m->Q; m->sres[1] = m->g;
  if (term_qp(m->sarg, m->sres, m->iw, m->w, 0)) return 1;
#if CMPC_QP_RICCATI /* the QP goes to the Riccati QP only: HPIPM's is not loaded */
  cmpc_load_rqp(m, X, U);
#else
  cmpc_load_hpipm(m, X, U);
#endif
  return 0;
}

/* Largest violation of the hard state bounds (and path constraints) by the nonlinear successor
 * F(x0, u0) of the first stage, 0 when inside; 1e300 when the evaluation fails. The QP bounds the
 * linearised successor only: this is what the real-time iteration's correction checks. Leaves the
 * successor in m->xf. */
static double cmpc_first_violation(cmpc_t *m, const double *x0, const double *u0) {
  if (cmpc_successor(m, x0, u0)) return 1e300;
  double v = 0.0;
  for (int i = 0; i < CMPC_NBX; ++i) {
    double x = m->xf[CMPC_IDXBX[i]], lo = CMPC_XMIN[i] - x, hi = x - CMPC_XMAX[i];
    if (!(lo <= v)) v = lo; /* also catches NaN */
    if (!(hi <= v)) v = hi;
  }
  for (int i = 0; i < CMPC_NC; ++i) {
    double lo = CMPC_CMIN[i] - m->cf[i], hi = m->cf[i] - CMPC_CMAX[i];
    if (!(lo <= v)) v = lo;
    if (!(hi <= v)) v = hi;
  }
  return v;
}

/* Move u0 (in place) the least that brings the nonlinear successor F(x0, u0) back inside the hard
 * state bounds (Gauss-Newton steps with the first stage's B on the components that left a bound,
 * which are then held on it; inputs that saturate stay at their bound). v: the violation of u0 as
 * cmpc_first_violation measured it (its successor in m->xf). Returns the violation left, the
 * successor of the corrected u0 in m->xf. */
static double cmpc_project_first(cmpc_t *m, const double *x0, double *u0, double v, double tol, int max_iter) {
  const double *xf = m->xf;
  double r[CMPC_NX], rows[CMPC_NX], frozen[CMPC_NU], du[CMPC_NU];
  for (int i = 0; i < CMPC_NX; ++i) rows[i] = 0.0;
  for (int i = 0; i < CMPC_NU; ++i) frozen[i] = 0.0;
  for (int it = 0; it < max_iter && v > tol; ++it) {
    int any = 0;
    for (int i = 0; i < CMPC_NX; ++i) r[i] = 0.0;
    for (int i = 0; i < CMPC_NBX; ++i) {
      int j = CMPC_IDXBX[i];
      double x = xf[j], t = x < CMPC_XMIN[i] ? CMPC_XMIN[i] : (x > CMPC_XMAX[i] ? CMPC_XMAX[i] : x);
      if (t != x) rows[j] = 1.0;
      if (rows[j] != 0.0) { r[j] = t - x; any = 1; }
    }
    if (!any) break; /* only path constraints (collocation points) violated: not corrected here */
    if (cmpc_project_step(m->B0, r, rows, frozen, du)) break;
    int any_free = 0;
    for (int i = 0; i < CMPC_NU; ++i) {
      double u = u0[i] + du[i];
      if (u <= CMPC_UMIN[i]) { u = CMPC_UMIN[i]; frozen[i] = 1.0; }
      if (u >= CMPC_UMAX[i]) { u = CMPC_UMAX[i]; frozen[i] = 1.0; }
      if (frozen[i] == 0.0) any_free = 1;
      u0[i] = u;
    }
    v = cmpc_first_violation(m, x0, u0);
    if (!any_free) break;
  }
  return v;
}

/* Exact-Hessian builds: weight theta of the curvature in the prepared QP's Hessian, reloaded into
 * HPIPM without evaluating the stages again (the fallback when the exact QP is not solved). */
void cmpc_set_theta(void *handle, double theta) {
  cmpc_t *m = (cmpc_t *)handle;
  m->theta = theta;
  m->cond_stale = 1;
  for (int k = 0; k < CMPC_N; ++k) cmpc_load_hessian(m, k);
}

/* Fix the initial state and solve the prepared QP. Outputs the steps dX, dU, the gap
 * multipliers PI (CMPC_N x CMPC_NX), the path-constraint multipliers NUC (CMPC_N x CMPC_NC: lam_ug - lam_lg
 * of the general constraints of stages 0..N-1, also when they are soft: HPIPM keeps the slacks'
 * multipliers apart) and stats = [status, iterations, max_res_stat, max_res_eq, max_res_ineq,
 * max_res_comp, largest gap at the linearisation point], and stats[12] the seconds HPIPM's solve took
 * (the glue's clock). Returns HPIPM's status (0: solved). */
int cmpc_feedback(void *handle, const double *x0, double *dX, double *dU, double *PI, double *NUC, double *stats) {
  cmpc_t *m = (cmpc_t *)handle;
#if CMPC_QP_RICCATI /* Gauss-Newton only: no multipliers are needed, and none are returned */
  memset(PI, 0, sizeof(double) * CMPC_N * CMPC_NX);
  if (CMPC_NC > 0) memset(NUC, 0, sizeof(double) * CMPC_N * CMPC_NC);
  return cmpc_rqp_feedback(m, x0, dX, dU, stats);
#endif
  for (int i = 0; i < CMPC_NX; ++i) m->lo[i] = x0[i] - m->xbar0[i];
  d_ocp_qp_set_lbx(0, m->lo, &m->qp);
  d_ocp_qp_set_ubx(0, m->lo, &m->qp);
  double t0 = cmpc_now();
  cmpc_hpipm_solve(m);
  stats[12] = cmpc_now() - t0;
  int status, iter;
  d_ocp_qp_ipm_get_status(m->ws, &status);
  d_ocp_qp_ipm_get_iter(m->ws, &iter);
  for (int k = 0; k <= CMPC_N; ++k) d_ocp_qp_sol_get_x(k, &m->sol, dX + k * CMPC_NX);
  for (int k = 0; k < CMPC_N; ++k) d_ocp_qp_sol_get_u(k, &m->sol, dU + k * CMPC_NU);
  for (int k = 0; k < CMPC_N; ++k) d_ocp_qp_sol_get_pi(k, &m->sol, PI + k * CMPC_NX);
  if (CMPC_NC > 0) {
    double lam_lg[CMPC_NC + 1], lam_ug[CMPC_NC + 1];
    for (int k = 0; k < CMPC_N; ++k) {
      d_ocp_qp_sol_get_lam_lg(k, &m->sol, lam_lg);
      d_ocp_qp_sol_get_lam_ug(k, &m->sol, lam_ug);
      for (int i = 0; i < CMPC_NC; ++i) NUC[k * CMPC_NC + i] = lam_ug[i] - lam_lg[i];
    }
  }
  stats[0] = status;
  stats[1] = iter;
  d_ocp_qp_ipm_get_max_res_stat(m->ws, stats + 2);
  d_ocp_qp_ipm_get_max_res_eq(m->ws, stats + 3);
  d_ocp_qp_ipm_get_max_res_ineq(m->ws, stats + 4);
  d_ocp_qp_ipm_get_max_res_comp(m->ws, stats + 5);
  stats[6] = m->gapmax;
  return status;
}

/* Largest violation of the input bounds by U and, with hard state bounds, of the state bounds by
 * X[1..N] (x0 is fixed by the QP), 0 inside; NaN counts as a violation (1e300). */
static double cmpc_iterate_violation(const double *X, const double *U) {
  double v = 0.0;
  for (int k = 0; k < CMPC_N; ++k)
    for (int i = 0; i < CMPC_NU; ++i) {
      double u = U[k * CMPC_NU + i], lo = CMPC_UMIN[i] - u, hi = u - CMPC_UMAX[i];
      if (u != u) return 1e300;
      if (lo > v) v = lo;
      if (hi > v) v = hi;
    }
  if (CMPC_SOFT) return v;
  for (int k = 1; k <= CMPC_N; ++k)
    for (int i = 0; i < CMPC_NBX; ++i) {
      double x = X[k * CMPC_NX + CMPC_IDXBX[i]], lo = CMPC_XMIN[i] - x, hi = x - CMPC_XMAX[i];
      if (x != x) return 1e300;
      if (lo > v) v = lo;
      if (hi > v) v = hi;
    }
  return v;
}

/* The tolerances of the configured preset's solves (the second preset keeps its own). */
void cmpc_set_tol(void *handle, double tol) {
  struct d_ocp_qp_ipm_arg *arg = &((cmpc_t *)handle)->args[0];
  d_ocp_qp_ipm_arg_set_tol_stat(&tol, arg);
  d_ocp_qp_ipm_arg_set_tol_eq(&tol, arg);
  d_ocp_qp_ipm_arg_set_tol_ineq(&tol, arg);
  d_ocp_qp_ipm_arg_set_tol_comp(&tol, arg);
}

/* Solve the following QPs with the second preset (on != 0: the SQP endgame) or the configured one. */
void cmpc_use_endgame(void *handle, int on) {
  cmpc_t *m = (cmpc_t *)handle;
  m->endgame = on != 0;
  m->arg = &m->args[m->endgame];
  m->ws = &m->wss[m->endgame];
}

/* The iterate's bound violation (cmpc_iterate_violation) for X, U loaded from elsewhere. */
double cmpc_violation(void *handle, const double *X, const double *U) {
  (void)handle;
  return cmpc_iterate_violation(X, U);
}

/* One full SQP step in one call (the feedback phase of a real-time iteration): fix x0 and solve the
 * prepared QP (when HPIPM does not solve it, again with the second preset; an exact-Hessian build
 * then with the curvature weighted 0.5, then 0); when solved, take the full step in place (X += dX,
 * U += dU, LAM = pi, LAMC = the path multipliers) and, when tol > 0 and the nonlinear successor
 * F(x0, U[0]) leaves a hard state bound by more than tol, correct U[0] (cmpc_project_first) and set
 * X[1] to the corrected successor. Unsolved: X, U, LAM untouched.
 * stats as cmpc_feedback's (7 entries), then [7] 1 when U[0] was corrected, [8] 1 when the
 * Hessian fell back, [9] the iterate's bound violation (cmpc_iterate_violation), [10] the largest
 * |dX|, |dU| of the step (0 when unsolved), [11] 1 when the QP was solved again with the second
 * preset (args[1], HPIPM's robust one unless configured) after the first failed, [12] the seconds
 * HPIPM's solves of every attempt took. Returns the status. */
int cmpc_step(void *handle, const double *x0, double *X, double *U, double *LAM, double *LAMC, double tol, double *stats) {
  cmpc_t *m = (cmpc_t *)handle;
  int status = cmpc_feedback(handle, x0, m->dX, m->dU, m->PI, m->NUC, stats);
  stats[7] = 0.0;
  stats[8] = 0.0;
  stats[11] = 0.0;
  int endgame = m->endgame;
  double iters = stats[1], t_qp = stats[12]; /* the interior-point iterations and time of every attempt */
  if (status != 0 && !endgame && !CMPC_QP_RICCATI) { /* the same QP again with the second (robust) preset */
    stats[11] = 1.0;
    cmpc_use_endgame(handle, 1);
    status = cmpc_feedback(handle, x0, m->dX, m->dU, m->PI, m->NUC, stats);
    iters += stats[1];
    t_qp += stats[12];
  }
#if CMPC_EXACT_HESSIAN
  if (status != 0) {
    stats[8] = 1.0;
    double thetas[2] = {0.5, 0.0};
    for (int t = 0; t < 2 && status != 0; ++t) {
      cmpc_set_theta(handle, thetas[t]);
      status = cmpc_feedback(handle, x0, m->dX, m->dU, m->PI, m->NUC, stats);
      iters += stats[1];
      t_qp += stats[12];
    }
    cmpc_set_theta(handle, 1.0);
  }
#endif
  cmpc_use_endgame(handle, endgame);
  stats[1] = iters;
  stats[12] = t_qp;
  stats[10] = 0.0;
  if (status == 0) {
    double step = 0.0;
    for (int i = 0; i < (CMPC_N + 1) * CMPC_NX; ++i) {
      X[i] += m->dX[i];
      double a = m->dX[i] < 0 ? -m->dX[i] : m->dX[i];
      if (!(a <= step)) step = a;
    }
    for (int i = 0; i < CMPC_N * CMPC_NU; ++i) {
      U[i] += m->dU[i];
      double a = m->dU[i] < 0 ? -m->dU[i] : m->dU[i];
      if (!(a <= step)) step = a;
    }
    stats[10] = step;
    memcpy(LAM, m->PI, sizeof(m->PI));
    if (CMPC_NC > 0) memcpy(LAMC, m->NUC, sizeof(double) * CMPC_N * CMPC_NC);
    double v = !CMPC_SOFT && tol > 0.0 ? cmpc_first_violation(m, x0, U) : 0.0;
    if (v > tol) {
      cmpc_project_first(m, x0, U, v, tol, 4);
      memcpy(X + CMPC_NX, m->xf, sizeof(m->xf));
      stats[7] = 1.0;
    }
  }
  stats[9] = cmpc_iterate_violation(X, U);
  return status;
}
