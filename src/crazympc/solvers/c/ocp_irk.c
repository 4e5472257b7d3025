/* crazympc: the implicit interval of condensed collocation (CMPC_IRK builds), part of the glue
 * (see ocp_sqp.h): Newton's method on the collocation equations G(x, z, u) = 0 with BLASFEO's LU,
 * the sensitivities S = dz/d(x, u) = -Gz^-1 Gw, and the stage's QP data from them. */
#if CMPC_IRK

/* Thread t's BLASFEO work (64-byte aligned). Returns 0, or 1 when the memory cannot be allocated. */
static int cmpc_irk_alloc(cmpc_t *m) {
  for (int t = 0; t < m->threads; ++t) {
    cmpc_irk_t *w = &m->irk[t];
    int sq = blasfeo_memsize_dmat(CMPC_NZC, CMPC_NZC), rect = blasfeo_memsize_dmat(CMPC_NZC, CMPC_NZ);
    int jt = blasfeo_memsize_dmat(CMPC_NZ, CMPC_NR), hh = blasfeo_memsize_dmat(CMPC_NZ, CMPC_NZ);
    w->mem = calloc(1, 2 * sq + 2 * rect + jt + 2 * hh + 64);
    if (!w->mem) return 1;
    char *a = (char *)(((size_t)w->mem + 63) / 64 * 64); /* BLASFEO wants 64-byte aligned memory */
    blasfeo_create_dmat(CMPC_NZC, CMPC_NZC, &w->J, a);
    blasfeo_create_dmat(CMPC_NZC, CMPC_NZC, &w->LU, a + sq);
    blasfeo_create_dmat(CMPC_NZC, CMPC_NZ, &w->rhs, a + 2 * sq);
    blasfeo_create_dmat(CMPC_NZC, CMPC_NZ, &w->sol, a + 2 * sq + rect);
    blasfeo_create_dmat(CMPC_NZ, CMPC_NR, &w->Jt, a + 2 * sq + 2 * rect);
    blasfeo_create_dmat(CMPC_NZ, CMPC_NZ, &w->H, a + 2 * sq + 2 * rect + jt);
    blasfeo_create_dmat(CMPC_NZ, CMPC_NZ, &w->zero, a + 2 * sq + 2 * rect + jt + hh);
  }
  return 0;
}

static void cmpc_irk_free(cmpc_t *m) {
  for (int t = 0; t < m->threads; ++t) free(m->irk[t].mem);
}

/* The work sizes of the generated pieces of the implicit interval. */
static void cmpc_irk_grow_work(casadi_int *sz) {
  cmpc_grow_work(sz, irk_guess_work);
  cmpc_grow_work(sz, irk_newton_work);
  cmpc_grow_work(sz, irk_sens_work);
  cmpc_grow_work(sz, stage_post_work);
  cmpc_grow_work(sz, irk_out_work);
}

/* Solve the first n columns of Gz Y = R in place (R: CMPC_NZC x n, column-major) with the LU in w. */
static void cmpc_irk_lu_solve(cmpc_irk_t *w, int n, double *R) {
  blasfeo_pack_dmat(CMPC_NZC, n, R, CMPC_NZC, &w->rhs, 0, 0);
  blasfeo_drowpe(CMPC_NZC, w->ipiv, &w->rhs);
  blasfeo_dtrsm_llnu(CMPC_NZC, n, 1.0, &w->LU, 0, 0, &w->rhs, 0, 0, &w->sol, 0, 0);
  blasfeo_dtrsm_lunn(CMPC_NZC, n, 1.0, &w->LU, 0, 0, &w->sol, 0, 0, &w->rhs, 0, 0);
  blasfeo_unpack_dmat(CMPC_NZC, n, &w->rhs, 0, 0, R, CMPC_NZC);
}

/* The collocation equations G(x, z, u) = 0 of one interval solved for z (in w->z) by Newton's method
 * from the Euler guess, to max |G| <= CMPC_IRK_TOL in at most CMPC_IRK_MAX_ITER steps; with
 * factor_solution, the LU of Gz at the solution is left in w (the sensitivities' factorisation).
 * Returns 0, or 1 when an evaluation fails or Newton's method does not converge. */
static int cmpc_irk_solve(cmpc_t *m, int t, const double *x, const double *u, int factor_solution) {
  cmpc_irk_t *w = &m->irk[t];
  const casadi_real **arg = m->targ[t];
  casadi_real **res = m->tres[t];
  arg[0] = x; arg[1] = u; res[0] = w->z;
  if (irk_guess(arg, res, m->tiw[t], m->tw[t], 0)) return 1;
  for (int it = 0;; ++it) {
    arg[0] = x; arg[1] = w->z; arg[2] = u; res[0] = w->G; res[1] = w->Gz;
    if (irk_newton(arg, res, m->tiw[t], m->tw[t], 0)) return 1;
    double nrm = 0.0;
    for (int i = 0; i < CMPC_NZC; ++i) {
      double a = w->G[i] < 0 ? -w->G[i] : w->G[i];
      if (!(a <= nrm)) nrm = a; /* also catches NaN */
    }
    if (!(nrm < 1e300)) return 1;
    int converged = nrm <= CMPC_IRK_TOL;
    if (converged && !factor_solution) return 0;
    if (!converged && it >= CMPC_IRK_MAX_ITER) return 1;
    blasfeo_pack_dmat(CMPC_NZC, CMPC_NZC, w->Gz, CMPC_NZC, &w->J, 0, 0);
    blasfeo_dgetrf_rp(CMPC_NZC, CMPC_NZC, &w->J, 0, 0, &w->LU, 0, 0, w->ipiv);
    if (converged) return 0;
    cmpc_irk_lu_solve(w, 1, w->G); /* the Newton step */
    for (int i = 0; i < CMPC_NZC; ++i) w->z[i] -= w->G[i];
  }
}

/* Stage k's linearisation into m->stage[k] through the glue's Newton solve (thread t's work).
 * Returns 0, or 1 on a failure. */
static int cmpc_irk_stage_eval(cmpc_t *m, int t, int k, const double *X, const double *U, const double *P) {
  const casadi_real **arg = m->targ[t];
  casadi_real **res = m->tres[t];
  cmpc_stage_t *st = &m->stage[k];
  const double *x = X + k * CMPC_NX, *u = U + k * CMPC_NU;
  cmpc_irk_t *w = &m->irk[t];
  if (cmpc_irk_solve(m, t, x, u, 1)) return 1;
  arg[0] = x; arg[1] = w->z; arg[2] = u; res[0] = w->Gw;
  if (irk_sens(arg, res, m->tiw[t], m->tw[t], 0)) return 1;
  cmpc_irk_lu_solve(w, CMPC_NZ, w->Gw); /* Gz^-1 Gw: the sensitivities are its negative */
  for (int i = 0; i < CMPC_NZC * CMPC_NZ; ++i) w->S[i] = -w->Gw[i];
  arg[0] = x; arg[1] = u; arg[2] = X + (k + 1) * CMPC_NX; arg[3] = P + k * CMPC_NP; arg[4] = w->z; arg[5] = w->S;
  res[0] = st->A; res[1] = st->B; res[2] = st->b; res[3] = w->Js; res[4] = w->rs;
  res[5] = st->C; res[6] = st->D; res[7] = st->c;
  if (stage_post(arg, res, m->tiw[t], m->tw[t], 0)) return 1;
  /* The Gauss-Newton Hessian Js' Js (BLASFEO) and the gradient Js' rs. */
  blasfeo_pack_tran_dmat(CMPC_NR, CMPC_NZ, w->Js, CMPC_NR, &w->Jt, 0, 0);
  blasfeo_dgemm_nt(CMPC_NZ, CMPC_NZ, CMPC_NR, 1.0, &w->Jt, 0, 0, &w->Jt, 0, 0, 0.0, &w->zero, 0, 0, &w->H, 0, 0);
  blasfeo_unpack_dmat(CMPC_NZ, CMPC_NZ, &w->H, 0, 0, st->H, CMPC_NZ);
  for (int j = 0; j < CMPC_NZ; ++j) {
    double a = 0.0;
    for (int i = 0; i < CMPC_NR; ++i) a += w->Js[i + CMPC_NR * j] * w->rs[i];
    st->g[j] = a;
  }
  return 0;
}

/* The nonlinear successor and the path constraints of the implicit interval into m->xf, m->cf. */
static int cmpc_irk_successor(cmpc_t *m, const double *x, const double *u) {
  if (cmpc_irk_solve(m, 0, x, u, 0)) return 1;
  m->sarg[0] = x; m->sarg[1] = m->irk[0].z;
  m->sres[0] = m->xf; m->sres[1] = m->cf;
  return irk_out(m->sarg, m->sres, m->iw, m->w, 0) != 0;
}

#endif
