/*
 * adc.c: ADC1, ADC2, ADC3 in triple injected simultaneous mode. Phase a on ADC1, b on
 * ADC2, c on ADC3; four injected conversions each (ranks in board_config.h: ADC1's rank 4
 * is the DC link, ADC2's and ADC3's repeat their rank 3 for the same length). ADC1 is the
 * master: its JEXTSEL/JEXTEN start all three on TIM1 TRGO, and its JEOC (the only enabled
 * interrupt) marks the end of the sequence on all three, which have the same length and
 * sample times.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

#if (ADC1_JSQR_VALUE >> 20) != (ADC2_JSQR_VALUE >> 20) || (ADC1_JSQR_VALUE >> 20) != (ADC3_JSQR_VALUE >> 20)
#error "simultaneous mode needs the same injected sequence length on ADC1..3"
#endif

#define ADC_TSTAB_US 3u  /* ADC power-up time after ADON (DS8626: tSTAB <= 3 us) */

static void adc_unit(uint32_t adc, uint32_t jsqr, uint32_t smpr1, uint32_t smpr2,
                     uint32_t cr1_irq, uint32_t cr2_trigger)
{
    ADC_CR1(adc) = ADC_CR1_SCAN | cr1_irq;     /* 12 bit (RES = 00), scan the injected group */
    ADC_SMPR1(adc) = smpr1;                    /* sample time of IN10..18 */
    ADC_SMPR2(adc) = smpr2;                    /* sample time of IN0..9 */
    ADC_JSQR(adc) = jsqr;                      /* JL = N - 1, channels in JSQ(5-N)..JSQ4 */
    ADC_CR2(adc) = cr2_trigger;                /* injected trigger (master only) */
    ADC_CR2(adc) |= ADC_CR2_ADON;              /* power on */
}

void adc_setup(void)
{
    rcc_enable(&RCC_APB2ENR, RCC_APB2ENR_ADC1EN | RCC_APB2ENR_ADC2EN | RCC_APB2ENR_ADC3EN); /* clocks */
    ADC_CCR = (ADC_ADCPRE_BITS << ADC_CCR_ADCPRE_SHIFT) |
              ADC_CCR_MULTI_TRIPLE_INJ;        /* ADC clock from PCLK2; triple injected simultaneous */
    adc_unit(ADC1_BASE, ADC1_JSQR_VALUE, ADC1_SMPR1_VALUE, ADC1_SMPR2_VALUE, ADC_CR1_JEOCIE,
             (ADC_JEXTSEL_BITS << ADC_CR2_JEXTSEL_SHIFT) | ADC_CR2_JEXTEN_RISING);
    /* Slaves: no trigger of their own, ADC1 starts them; no interrupt. */
    adc_unit(ADC2_BASE, ADC2_JSQR_VALUE, ADC2_SMPR1_VALUE, ADC2_SMPR2_VALUE, 0u, 0u);
    adc_unit(ADC3_BASE, ADC3_JSQR_VALUE, ADC3_SMPR1_VALUE, ADC3_SMPR2_VALUE, 0u, 0u);
    delay_cycles(ADC_TSTAB_US * (BOARD_SYSCLK_HZ / 1000000u));  /* let the ADCs settle */
}
