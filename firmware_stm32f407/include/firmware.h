/*
 * firmware.h: the hand-written board layer (setup functions, ISR glue, telemetry).
 */
#ifndef FIRMWARE_H
#define FIRMWARE_H

#include <stdint.h>

/* Firmware-side telemetry, readable with a debugger (the controller's own telemetry is in
 * fw_ctrl_out.telemetry, control.c). */
typedef struct {
    uint32_t isr_cycles;      /* last control ISR, DWT cycles from entry to exit */
    uint32_t isr_cycles_max;  /* worst control ISR since reset */
    uint32_t isr_count;       /* control periods run */
    uint32_t isr_overruns;    /* the next sequence completed before the ISR ended */
    uint32_t break_count;     /* hardware breaks (BKIN) seen */
} fw_telemetry_t;

extern volatile fw_telemetry_t fw_telemetry;

/* Operator reset request: write 1 (debugger today, a button or UART later); the next
 * control step receives CTRL_IN_RESET and the break latch re-arms if BKIN is inactive. */
extern volatile uint32_t fw_reset_request;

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
void control_init(void);      /* control.c: controller state, interrupt priorities */

#endif /* FIRMWARE_H */
