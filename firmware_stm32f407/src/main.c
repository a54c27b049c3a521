/*
 * main.c: bring-up order and the main loop. The control runs in the control interrupt
 * (control.c); the main loop serves the operator link (link.c) in the time the
 * interrupts leave.
 */
#include "firmware.h"

/* The main loop's idle point: one pass of the loop done. Its own function, so that the
 * processor-in-the-loop emulation finds where the main loop may wait for time to pass. */
__attribute__((noinline)) void fw_idle(void)
{
    __asm__ volatile ("" ::: "memory");
}

int main(void)
{
    clock_setup();          /* 168 MHz from HSE */
    cycle_counter_setup();  /* DWT: ISR timing, short delays */
    debug_freeze_setup();   /* a debugger halt stops TIM1 (outputs off) and the IWDG */
    control_init();         /* controller state; interrupt priorities and enables */
    gpio_setup();           /* ADC inputs analog, BKIN on AF1 with its pull, the link's pins */
    tim1_setup();           /* PWM configured, outputs at idle (MOE = 0), counter stopped */
    gpio_pwm_setup();       /* only now do the output pins leave their reset (input) state */
    adc_setup();            /* armed on TIM1 TRGO */
    link_init();            /* the operator link's USART and its interrupt */
    tim1_start();           /* first update: first conversions, first control ISR */
    iwdg_setup();           /* from here on the control ISR must run every period */

    /* No sleep (WFI): constant interrupt latency, and the debugger stays attached. */
    for (;;) {
        link_service();
        fw_idle();
    }
}
