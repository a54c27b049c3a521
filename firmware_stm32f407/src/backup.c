/*
 * backup.c: the faults that survive a reset. The fault word, the time of the trip and the
 * reset cause are kept in the backup SRAM (fw_backup_record_t, firmware.h); at boot the
 * recorded fault and an IWDG reset are latched into the controller (control_init), so the
 * converter stays in FAULT until an acknowledge. A processor fault (HardFault, MemManage,
 * BusFault, UsageFault) switches the power stage off first, records CTRL_FAULT_MCU_FAULT
 * with the stacked PC and resets the MCU.
 *
 * Backup SRAM access (RM0090 5.1.2 "Battery backup domain", 6.3.10/6.3.13): PWR clock on,
 * PWR_CR.DBP (write access to the backup domain), then the BKPSRAM clock. The backup
 * regulator (PWR_CSR.BRE) is left off: the record only has to survive a reset, not a
 * power loss (that needs VBAT and BRE).
 */
#include "board_config.h"
#include "firmware.h"
#include "pllc_controller.h"
#include "stm32f407_regs.h"

extern uint32_t _estack[];

uint32_t fw_reset_cause;
uint32_t fw_boot_latch;
/* fw_bkp_fault is defined in control.c, beside the ISR's other variables (one base address) */

uint32_t backup_boot(void)
{
    rcc_enable(&RCC_APB1ENR, RCC_APB1ENR_PWREN);      /* PWR clock (errata: DSB, read back) */
    PWR_CR |= PWR_CR_DBP;                              /* backup domain writable */
    rcc_enable(&RCC_AHB1ENR, RCC_AHB1ENR_BKPSRAMEN);  /* backup SRAM clock */

    const uint32_t csr = RCC_CSR;                      /* why did we reset? */
    RCC_CSR |= RCC_CSR_RMVF;                           /* clear the flags for the next boot */

    volatile fw_backup_record_t *r = FW_BKP;
    uint32_t latch = 0u;
    if (r->magic != FW_BKP_MAGIC) {                    /* first power-up: no record yet */
        r->fault = 0u;
        r->fault_check = ~0u;
        r->isr_count = 0u;
        r->pc = 0u;
        r->boots = 0u;
        r->magic = FW_BKP_MAGIC;
    } else if (r->fault_check != ~r->fault) {          /* torn or corrupted: do not trust it */
        latch = CTRL_FAULT_MCU_FAULT;
    } else {
        latch = r->fault;                              /* the trip before the reset, if any */
    }
    r->reset_cause = csr;
    r->boots = r->boots + 1u;
    if ((csr & RCC_CSR_IWDGRSTF) != 0u) {
        latch |= CTRL_FAULT_WATCHDOG;                  /* the control ISR stopped refreshing */
    }
    if (latch != 0u && (r->fault != latch || r->fault_check != ~latch)) {
        /* into the record now, not at the first ISR: RMVF has cleared IWDGRSTF, and a
         * second reset before that ISR (the reset pin, a brown-out during the HSE start)
         * would forget the watchdog, or trust a torn record again */
        if (r->fault_check != ~r->fault || r->fault == 0u) {
            r->isr_count = 0u;                         /* no time of its own: the boot */
        }
        r->fault = latch;
        r->fault_check = ~latch;
    }
    fw_bkp_fault = (r->fault_check == ~r->fault) ? r->fault : ~0u;
    fw_reset_cause = csr;
    fw_boot_latch = latch;
    return latch;
}

/* Called by the control ISR when fw_ctrl_out.fault differs from the record: a trip (the
 * first bits: the time is kept), more bits latched, or 0 after an acknowledge. */
void backup_fault_changed(uint32_t fault)
{
    volatile fw_backup_record_t *r = FW_BKP;
    if (fault != 0u && fw_bkp_fault == 0u) {
        r->isr_count = fw_telemetry.isr_count;         /* the time of the first trip */
        r->pc = 0u;
    }
    r->fault = fault;
    r->fault_check = ~fault;
    fw_bkp_fault = fault;
}

/* C part of the processor-fault handler, on a fresh stack: record and reset. */
__attribute__((noreturn, used)) void fw_fault_reset(const uint32_t *frame)
{
    const uintptr_t a = (uintptr_t)frame;
    const uintptr_t top = (uintptr_t)_estack;
    uint32_t pc = 0u;
    if ((a & 3u) == 0u && a >= top - 0x20000u && a <= top - 32u) {
        pc = frame[6];                                 /* the basic frame: r0-r3, r12, lr, pc, xpsr */
    }
    volatile fw_backup_record_t *r = FW_BKP;
    const uint32_t fault = (fw_bkp_fault == ~0u ? 0u : fw_bkp_fault) | CTRL_FAULT_MCU_FAULT;
    if (fw_bkp_fault == 0u) {
        r->isr_count = fw_telemetry.isr_count;
    }
    r->pc = pc;
    r->fault = fault;
    r->fault_check = ~fault;
    __asm__ volatile ("dsb" ::: "memory");
    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_SYSRESETREQ;  /* reset the MCU */
    __asm__ volatile ("dsb" ::: "memory");
    for (;;) {
    }
}

/* HardFault, MemManage, BusFault, UsageFault: outputs off first (MOE = 0), with no stack and
 * no call (the fault may be a stack overflow, or inside TIM1 code), then the frame pointer
 * (MSP or PSP, EXC_RETURN bit 2), a fresh stack and the C part. */
__attribute__((naked)) void fw_fault_handler(void)
{
    __asm__ volatile (
        "ldr   r0, =%c0\n\t"         /* &TIM1_BDTR */
        "ldr   r1, [r0]\n\t"
        "bic   r1, r1, %1\n\t"       /* MOE = 0: outputs to their idle level */
        "str   r1, [r0]\n\t"
        "tst   lr, #4\n\t"
        "ite   eq\n\t"
        "mrseq r0, msp\n\t"
        "mrsne r0, psp\n\t"
        "ldr   r1, =_estack\n\t"
        "mov   sp, r1\n\t"
        "b     fw_fault_reset\n\t"
        ".ltorg\n\t"
        :: "i"(TIM1_BASE + 0x44u), "i"(TIM_BDTR_MOE));
}

void HardFault_Handler(void) __attribute__((alias("fw_fault_handler")));
void MemManage_Handler(void) __attribute__((alias("fw_fault_handler")));
void BusFault_Handler(void) __attribute__((alias("fw_fault_handler")));
void UsageFault_Handler(void) __attribute__((alias("fw_fault_handler")));
