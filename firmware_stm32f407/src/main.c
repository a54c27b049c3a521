/*
 * main.c: bring-up order and the idle loop. Everything after start-up happens in the
 * control interrupt (control.c).
 */
#include "firmware.h"

int main(void)
{
    clock_setup();          /* 168 MHz from HSE */
    cycle_counter_setup();  /* DWT: ISR timing, short delays */
    debug_freeze_setup();   /* a debugger halt stops TIM1 (outputs off) and the IWDG */
    control_init();         /* controller state; interrupt priorities and enables */
    gpio_setup();           /* ADC inputs analog, BKIN on AF1 with its pull */
    tim1_setup();           /* PWM configured, outputs at idle (MOE = 0), counter stopped */
    gpio_pwm_setup();       /* only now do the output pins leave their reset (input) state */
    adc_setup();            /* armed on TIM1 TRGO */
    tim1_start();           /* first update: first conversions, first control ISR */
    iwdg_setup();           /* from here on the control ISR must run every period */

    /* Idle. No sleep (WFI): constant interrupt latency, and the debugger stays attached. */
    for (;;) {
    }
}
