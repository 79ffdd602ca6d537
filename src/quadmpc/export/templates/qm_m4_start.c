/*
 * qm_m4_start.c -- the reset vector of a Cortex-M4F replay image (STM32F405, qemu's
 * netduinoplus2): turn the FPU on (CPACR CP10, CP11 full access), then newlib's _start
 * (rdimon: semihosting I/O, .data and .bss, main, exit). Written by quadmpc.export; do not edit.
 */
extern void _start(void);
extern unsigned long __stack_top;

void qm_reset_handler(void)
{
    volatile unsigned long *cpacr = (volatile unsigned long *)0xE000ED88u;
    *cpacr |= (0xFul << 20);
    __asm volatile ("dsb\n\tisb");
    _start();
    for (;;) { }
}

static void qm_fault(void) { for (;;) { } }

__attribute__((section(".isr_vector"), used))
const void *const qm_vectors[16] = {
    &__stack_top, (const void *)qm_reset_handler, (const void *)qm_fault, (const void *)qm_fault,
    (const void *)qm_fault, (const void *)qm_fault, (const void *)qm_fault, 0, 0, 0, 0,
    (const void *)qm_fault, (const void *)qm_fault, 0, (const void *)qm_fault, (const void *)qm_fault,
};
