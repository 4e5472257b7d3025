/* crazympc MCU: the glue's entry points in the build's own precision (cmpc_real: float or double),
 * behind the float API of cmpc_mcu.h. The harness calls these, so that a float64 build is compared
 * with the host in double. */
#ifndef CMPC_MCU_RTI_H
#define CMPC_MCU_RTI_H

#include "cmpc_mcu.h"
#include "cmpc_qp.h"

int cmpc_mcu_feedback_real(const cmpc_real x[CMPC_NX], const cmpc_real x_ref[CMPC_NX], cmpc_real u[CMPC_NU]);
int cmpc_mcu_set_plan_real(const cmpc_real *X, const cmpc_real *U);
/* The first input of the current plan (what a failed feedback applies while the plan lasts). */
void cmpc_mcu_plan_input(cmpc_real u[CMPC_NU]);

#endif
