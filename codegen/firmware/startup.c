/*
 * Start-up of the qpmpc test firmware on QEMU's MPS2 boards (mps2-an500: Cortex-M7,
 * mps2-an386: Cortex-M4F): vector table, .data copy, .bss clear, FPU on, main(), then the
 * semihosting exit with main's status; output through the semihosting call SYS_WRITE0.
 * Not newlib's rdimon: its start-up initialises stdio, which allocates FILE buffers with
 * malloc. No heap: the linker script defines no `end`, so anything that pulled in malloc
 * (through sbrk) would fail to link.
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;
extern int main(void);
void qpmpc_exit(int status);

void Reset_Handler(void);
void Fault_Handler(void);

/* Armv7-M: initial stack pointer, reset, NMI, hard fault, memory, bus, usage fault. */
__attribute__((section(".isr_vector"), used)) void (*const qpmpc_vectors[16])(void) = {
    (void (*)(void))(uintptr_t)&_estack, Reset_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0,
    Fault_Handler, Fault_Handler,
};

/* The stack is painted with this word so that main can report its high-water mark. */
#define STACK_PAINT 0x5AA5C33Cu

void Reset_Handler(void) {
    uint32_t *src = &_sidata, *dst = &_sdata;
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    uint32_t *p, *sp;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss; dst++) *dst = 0;
    /* Paint the stack below the current frame (64 words of margin). */
    __asm volatile("mov %0, sp" : "=r"(sp));
    for (p = &_sstack; p < sp - 64; p++) *p = STACK_PAINT;
    *cpacr |= 0xFu << 20; /* CP10, CP11: full access (the FPU) */
    __asm volatile("dsb\n\tisb" ::: "memory");
    qpmpc_exit(main());
}

/* ARM semihosting: operation in r0, argument in r1, "bkpt 0xab" on M-profile. */
static uint32_t semihost(uint32_t op, const void *arg) {
    register uint32_t r0 __asm("r0") = op;
    register const void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* SYS_WRITE0: a NUL-terminated string to the host's console. */
void qpmpc_write0(const char *s) { semihost(0x04u, s); }

/* SYS_EXIT: application exit (QEMU's status 0) or run-time error (status 1). */
void qpmpc_exit(int status) {
    semihost(0x18u, (const void *)(uintptr_t)(status == 0 ? 0x20026u : 0x20023u));
    for (;;) {
    }
}

/* Bytes of stack used so far (the painted words that were overwritten). */
uint32_t qpmpc_stack_used(void) {
    const uint32_t *p = &_sstack;
    while (p < &_estack && *p == STACK_PAINT) p++;
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

void Fault_Handler(void) {
    qpmpc_write0("fault\n");
    qpmpc_exit(3);
}
