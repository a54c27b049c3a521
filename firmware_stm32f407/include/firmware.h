/*
 * firmware.h: the hand-written board layer (setup functions, ISR glue, telemetry).
 */
#ifndef FIRMWARE_H
#define FIRMWARE_H

#include <stdint.h>

#include "stm32f407_regs.h"

/* Firmware-side telemetry, readable with a debugger (the controller's own telemetry is in
 * fw_ctrl_out.telemetry, control.c). */
typedef struct {
    uint32_t isr_cycles;      /* last control ISR, DWT cycles from entry to exit */
    uint32_t isr_cycles_max;  /* worst control ISR since reset */
    uint32_t isr_count;       /* control periods run */
    uint32_t isr_overruns;    /* the next sequence completed before the ISR ended */
    uint32_t break_count;     /* hardware breaks (BKIN) seen */
    uint32_t obs_cycles;      /* last observer task (PendSV), DWT cycles from entry to exit,
                                 preemptions by the control ISR included */
    uint32_t obs_cycles_max;  /* its worst since reset */
} fw_telemetry_t;

extern volatile fw_telemetry_t fw_telemetry;

/* Fault acknowledge: write 1 (debugger today, the operator link later); the next control
 * step receives CTRL_IN_RESET (FAULT -> READY when no fault is present) and the break
 * latch re-arms if BKIN is inactive. */
extern volatile uint32_t fw_reset_request;

/* The operator link's enable (a level in bit 0: write 1 to enable, 0 to disable; 0 after
 * a reset): ORed with the enable input pin (board.enable_pin) into CTRL_IN_ENABLE. */
extern volatile uint32_t fw_link_enable;

/* --- the backup record (backup.c): what survives a reset of the MCU -------------------
 * In the 4 KiB backup SRAM (BKPSRAM_BASE), kept through every reset but a power loss
 * without VBAT (or a backup-domain reset). Valid when magic == FW_BKP_MAGIC; the fault
 * word is believed only when fault_check == ~fault (a reset in the middle of a write,
 * or a corrupted record, latches CTRL_FAULT_MCU_FAULT instead). */
#define FW_BKP_MAGIC 0x504C4C31u  /* "PLL1" */
typedef struct {
    uint32_t magic;        /* FW_BKP_MAGIC */
    uint32_t fault;        /* CTRL_FAULT_* of the last trip; 0 after an acknowledge */
    uint32_t fault_check;  /* ~fault */
    uint32_t isr_count;    /* fw_telemetry.isr_count (control periods since that boot) at the trip */
    uint32_t pc;           /* an MCU fault: the stacked PC of the faulting code (else 0) */
    uint32_t reset_cause;  /* RCC_CSR as read at the last boot, before RMVF cleared it */
    uint32_t boots;        /* boots since the record was made */
} fw_backup_record_t;

#define FW_BKP ((volatile fw_backup_record_t *)BKPSRAM_BASE)

extern uint32_t fw_reset_cause;   /* RCC_CSR at this boot (reset flags), for the debugger */
extern uint32_t fw_boot_latch;    /* the fault bits latched at this boot (record, watchdog) */
extern uint32_t fw_bkp_fault;     /* the fault word the record holds (the ISR compares) */

uint32_t backup_boot(void);                 /* at boot: reset cause, record; returns the bits to latch */
void backup_fault_changed(uint32_t fault);  /* the ISR: the output fault word changed */

void clock_setup(void);       /* clock.c: 168 MHz from HSE, flash wait states, buses */
void cycle_counter_setup(void);
void delay_cycles(uint32_t cycles);

/* Turn peripheral clocks on: ES0182 2.1.13 ("Delay after an RCC peripheral clock enabling":
 * the first accesses to a peripheral right after its clock enable may be lost, e.g. a
 * GPIOA_MODER read two instructions later, or ADC_CCR written one instruction later, which
 * loses the multi-ADC mode). The sheet's workarounds are a DSB after the enable or a read
 * back of the RCC register; this does both (the read back is what ST's HAL does). */
static inline void rcc_enable(volatile uint32_t *enr, uint32_t bits)
{
    *enr |= bits;
    (void)*enr;
    __asm__ volatile ("dsb" ::: "memory");
}
void debug_freeze_setup(void);
void gpio_setup(void);        /* gpio.c: ADC analog inputs, BKIN (AF1) */
void gpio_pwm_setup(void);    /* gpio.c: TIM1 outputs (AF1), after tim1_setup() */
void tim1_setup(void);        /* tim1.c: centre-aligned PWM, dead time, break; stopped */
void tim1_start(void);
void adc_setup(void);         /* adc.c: ADC1..3 triple injected simultaneous on TIM1 TRGO */
void iwdg_setup(void);        /* iwdg.c */
void control_init(void);      /* control.c: controller state (with the backup record), interrupt priorities */
/* control.c: new references (ctrl_set_reference) with the control interrupt masked for
 * the three stores, so that it takes all three at one period's boundary (the main loop) */
void control_set_reference(int32_t id_ref, int32_t iq_ref, uint32_t phi_ref);

/* --- the operator link (link_uart.c, link.c) ------------------------------------------- */
typedef struct {
    uint32_t rx_bytes;        /* bytes received (through the DMA) */
    uint32_t rx_errors;       /* overrun, framing, noise or parity errors seen by the USART */
    uint32_t tx_bytes;        /* bytes sent */
} fw_link_uart_t;
extern volatile fw_link_uart_t fw_link_uart;

typedef struct {
    uint32_t frames;          /* valid commands */
    uint32_t bad_frames;      /* frames dropped: COBS, length, version, code or CRC */
    uint32_t refused;         /* commands refused (with a reason) */
    uint32_t tx_dropped;      /* replies lost because the transmit ring was full */
    uint32_t samples_lost;    /* stream samples not sent (link full) */
    uint32_t ramp_errors;     /* ramps stopped on a set point without a steady state */
} fw_link_t;
extern volatile fw_link_t fw_link;

void link_uart_setup(void);                            /* the USART, its interrupt (after gpio_setup) */
uint32_t link_uart_read(uint8_t *out, uint32_t max);   /* received bytes, at most max */
int link_uart_write(const uint8_t *p, uint32_t n);     /* 1: queued whole; 0: no room, nothing queued */
uint32_t link_uart_tx_free(void);                      /* bytes the transmit ring can take */
void link_init(void);                                  /* the receiver and the USART */
void link_service(void);                               /* the main loop: commands, ramp, stream */
void fw_idle(void);                                    /* main.c: the main loop's idle point */

#endif /* FIRMWARE_H */
