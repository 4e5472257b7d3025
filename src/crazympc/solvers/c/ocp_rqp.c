/* crazympc: the host glue's adapter to the project's Riccati QP (cmpc_qp.h, cmpc_qp_riccati.c), with
 * CMPC_QP_RICCATI (solver.qp_method = riccati): cmpc_prepare loads the stage linearisations into the
 * Riccati QP's structure instead of HPIPM's and factorises it; cmpc_feedback solves it there.
 * Appended after ocp_irk.c, before ocp_sqp.c. */
#if CMPC_QP_RICCATI
/* The prepared QP for the Riccati QP (the stage linearisations, the terminal cost in m->Q and m->g,
 * the bounds as deviations from X, U) and its factorisation (everything but x0's part). */
static void cmpc_load_rqp(cmpc_t *m, const double *X, const double *U) {
  cmpc_ocp_qp *q = &m->rqp;
  for (int k = 0; k < CMPC_N; ++k) {
    const cmpc_stage_t *st = &m->stage[k];
    cmpc_qp_stage *s = &q->stage[k];
    memcpy(s->A, st->A, sizeof(s->A));
    memcpy(s->B, st->B, sizeof(s->B));
    memcpy(s->b, st->b, sizeof(s->b));
    memcpy(s->g, st->g, sizeof(s->g));
    s->H = st->H;
    const double *u = U + k * CMPC_NU, *x = X + (k + 1) * CMPC_NX;
    for (int i = 0; i < CMPC_NU; ++i) {
      q->lbu[k * CMPC_NU + i] = CMPC_UMIN[i] - u[i];
      q->ubu[k * CMPC_NU + i] = CMPC_UMAX[i] - u[i];
    }
    for (int i = 0; i < CMPC_NBX; ++i) {
      q->lbx[k * CMPC_NBX + i] = CMPC_XMIN[i] - x[CMPC_IDXBX[i]];
      q->ubx[k * CMPC_NBX + i] = CMPC_XMAX[i] - x[CMPC_IDXBX[i]];
    }
  }
  memcpy(q->HN, m->Q, sizeof(q->HN));
  memcpy(q->gN, m->g, sizeof(q->gN));
  m->rqp_ready = cmpc_rqp_prepare(&m->rqs, q) == 0;
}

/* cmpc_feedback with the Riccati QP: its exits as the glue's statuses (0 solved). */
static int cmpc_rqp_feedback(cmpc_t *m, const double *x0, double *dX, double *dU, double *stats) {
  double dx0[CMPC_NX];
  for (int i = 0; i < CMPC_NX; ++i) dx0[i] = x0[i] - m->xbar0[i];
  cmpc_qp_info info = {-1, 0};
  double t0 = cmpc_now();
  int ok = m->rqp_ready && cmpc_rqp_solve(&m->rqs, &m->rqp, dx0, dX, dU, &info);
  stats[12] = cmpc_now() - t0;
  int status = 0;
  if (!ok) {
    switch (info.exitflag) {
      case -2: status = 1; break; /* the iteration limit, as HPIPM's */
      case -3: status = 3; break; /* non-finite, as HPIPM's */
      case -4: status = CMPC_RQP_INFEASIBLE; break;
      case -5: status = CMPC_RQP_WORKING_SET_FULL; break;
      default: status = CMPC_RQP_FACTOR_FAILED;
    }
  }
  stats[0] = status;
  stats[1] = info.iterations;
  for (int i = 2; i < 6; ++i) stats[i] = 0.0;
  stats[6] = m->gapmax;
  return status;
}
#endif

