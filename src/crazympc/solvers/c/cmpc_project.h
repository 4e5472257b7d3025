/* crazympc: the RTI correction's Gauss-Newton step (the host's glue, ocp_sqp.c, and the MCU's,
 * mcu_rti.c).
 *
 * cmpc_project_step(B, r, rows, frozen, du): the least-norm du with the inputs marked frozen held
 * (du_j = 0) and B[rows] du = r[rows], Tikhonov-regularised by CMPC_PROJECT_EPS:
 *
 *   du = A' (A A' + eps I)^-1 r_S = (A' A + eps I)^-1 A' r_S,   A = B[S] diag(1 - frozen),
 *
 * S the rows marked in rows (B column-major, CMPC_NX x CMPC_NU). The two forms are the same
 * (push-through identity); the better conditioned one is factorised (Cholesky): m x m for no more
 * rows m = |S| than free inputs, else NU x NU (the regularised least-squares step; a frozen input's
 * row and column are eps alone, so its du is 0). With more rows than free inputs A A' is singular
 * but for eps, so the NU x NU form is the one that stays positive definite, in float32 as well.
 * Returns 0, or 1 when the system is not positive definite (the
 * caller stops correcting). No allocation: the work lives on the stack (at most NU x NU or
 * NX x NX reals).
 *
 * The includer defines CMPC_NX and CMPC_NU, and CMPC_PROJECT_REAL and CMPC_PROJECT_SQRT (the MCU:
 * cmpc_real, sqrtf in float32) or gets double and sqrt.
 */
#ifndef CMPC_PROJECT_H
#define CMPC_PROJECT_H

#include <math.h>

#ifndef CMPC_PROJECT_REAL
#define CMPC_PROJECT_REAL double
#endif
#ifndef CMPC_PROJECT_SQRT
#define CMPC_PROJECT_SQRT sqrt
#endif
#define CMPC_PROJECT_EPS 1e-10

/* Solve K y = b in place (b := y) for the n x n SPD K (column-major, overwritten by its Cholesky
 * factor L, K = L L'). Returns 0, or 1 when a pivot is not positive (or not finite). */
static int cmpc_project_chol_solve(CMPC_PROJECT_REAL *K, CMPC_PROJECT_REAL *b, int n) {
  for (int j = 0; j < n; ++j) {
    CMPC_PROJECT_REAL d = K[j + n * j];
    for (int k = 0; k < j; ++k) d -= K[j + n * k] * K[j + n * k];
    if (!(d > 0)) return 1; /* also NaN */
    d = CMPC_PROJECT_SQRT(d);
    K[j + n * j] = d;
    for (int i = j + 1; i < n; ++i) {
      CMPC_PROJECT_REAL s = K[i + n * j];
      for (int k = 0; k < j; ++k) s -= K[i + n * k] * K[j + n * k];
      K[i + n * j] = s / d;
    }
  }
  for (int i = 0; i < n; ++i) { /* L z = b */
    CMPC_PROJECT_REAL s = b[i];
    for (int k = 0; k < i; ++k) s -= K[i + n * k] * b[k];
    b[i] = s / K[i + n * i];
  }
  for (int i = n - 1; i >= 0; --i) { /* L' y = z */
    CMPC_PROJECT_REAL s = b[i];
    for (int k = i + 1; k < n; ++k) s -= K[k + n * i] * b[k];
    b[i] = s / K[i + n * i];
  }
  return 0;
}

static int cmpc_project_step(const CMPC_PROJECT_REAL *B, const CMPC_PROJECT_REAL *r, const CMPC_PROJECT_REAL *rows,
                             const CMPC_PROJECT_REAL *frozen, CMPC_PROJECT_REAL *du) {
  int sel[CMPC_NX], m = 0, nfree = 0;
  CMPC_PROJECT_REAL A[CMPC_NX * CMPC_NU]; /* A[i + m * j]: row sel[i] of B, free columns only */
  for (int i = 0; i < CMPC_NX; ++i)
    if (rows[i] != 0) sel[m++] = i;
  for (int j = 0; j < CMPC_NU; ++j) {
    du[j] = 0;
    nfree += frozen[j] == 0;
    for (int i = 0; i < m; ++i) A[i + m * j] = frozen[j] != 0 ? 0 : B[sel[i] + CMPC_NX * j];
  }
  if (m == 0) return 0;
  if (m <= nfree) { /* (A A' + eps I) y = r_S, du = A' y */
    CMPC_PROJECT_REAL K[CMPC_NU * CMPC_NU], y[CMPC_NU];
    for (int a = 0; a < m; ++a) {
      for (int b = 0; b < m; ++b) {
        CMPC_PROJECT_REAL s = a == b ? (CMPC_PROJECT_REAL)CMPC_PROJECT_EPS : 0;
        for (int j = 0; j < CMPC_NU; ++j) s += A[a + m * j] * A[b + m * j];
        K[a + m * b] = s;
      }
      y[a] = r[sel[a]];
    }
    if (cmpc_project_chol_solve(K, y, m)) return 1;
    for (int j = 0; j < CMPC_NU; ++j) {
      CMPC_PROJECT_REAL s = 0;
      for (int a = 0; a < m; ++a) s += A[a + m * j] * y[a];
      du[j] = s;
    }
    return 0;
  }
  CMPC_PROJECT_REAL K[CMPC_NU * CMPC_NU]; /* (A' A + eps I) du = A' r_S */
  for (int a = 0; a < CMPC_NU; ++a) {
    for (int b = 0; b < CMPC_NU; ++b) {
      CMPC_PROJECT_REAL s = a == b ? (CMPC_PROJECT_REAL)CMPC_PROJECT_EPS : 0;
      for (int i = 0; i < m; ++i) s += A[i + m * a] * A[i + m * b];
      K[a + CMPC_NU * b] = s;
    }
    CMPC_PROJECT_REAL s = 0;
    for (int i = 0; i < m; ++i) s += A[i + m * a] * r[sel[i]];
    du[a] = s;
  }
  return cmpc_project_chol_solve(K, du, CMPC_NU);
}

#endif
