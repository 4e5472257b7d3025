/* crazympc MCU: the host program that sizes the QP's static arena: it sets the QP workspace up as
 * cmpc_mcu_init does and prints the bytes DAQP allocated ("A used size late init"). Pointers are
 * 8 bytes here and 4 on the Cortex-M4, so the host's figure bounds the target's from above. */
#include <stdio.h>

#include "cmpc_qp.h"

int main(void) {
  unsigned long used, size, late;
  int init = cmpc_qp_init();
  cmpc_qp_memory(&used, &size, &late);
  printf("A %lu %lu %lu %d\n", used, size, late, init);
  return init != 0;
}
