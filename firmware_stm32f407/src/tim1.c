/*
 * tim1.c: TIM1 centre-aligned PWM on CH1..3 with complementary outputs and dead time,
 * break input, and TRGO on update for the ADC.
 *
 * Timing (docs/design.md, "Sampling and timing"): RCR = 1 gives one update per PWM period, on the counter's
 * turning point at ARR (RCR is written before the counter starts). The update (1) copies
 * the preloaded CCR1..3, and (2) is TRGO, which starts the injected conversions. The
 * control ISR writes the next CCRs, which take effect at the next update: one period of
 * delay. The outputs stay off (MOE = 0, AOE = 0) until the control ISR sets MOE.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

#define T TIM1_BASE

static void tim1_timebase(void)
{
    TIM_CR1(T) = TIM_CR1_CMS_CENTER1 | TIM_CR1_ARPE;  /* up/down counting, ARR preloaded, CKD = 00: t_DTS = t_CK_INT */
    TIM_PSC(T) = TIM1_PSC;                            /* counter clock = TIM1 clock / (PSC + 1) */
    TIM_ARR(T) = PWM_ARR;                             /* period 2 x ARR ticks */
    TIM_RCR(T) = TIM1_RCR;                            /* one update per period (at the overflow) */
    TIM_CR2(T) = TIM1_MMS_BITS << TIM_CR2_MMS_SHIFT;  /* TRGO = update; OISx = OISxN = 0: idle low */
}

static void tim1_outputs(void)
{
    TIM_CCR1(T) = PWM_ARR / 2u;                          /* 50 %: zero output voltage */
    TIM_CCR2(T) = PWM_ARR / 2u;                          /* 50 % */
    TIM_CCR3(T) = PWM_ARR / 2u;                          /* 50 % */
    TIM_CCMR1(T) = TIM_CCMR1_OC1M_PWM1 | TIM_CCMR1_OC1PE |
                   TIM_CCMR1_OC2M_PWM1 | TIM_CCMR1_OC2PE; /* PWM mode 1, CCR1/2 preloaded */
    TIM_CCMR2(T) = TIM_CCMR2_OC3M_PWM1 | TIM_CCMR2_OC3PE; /* PWM mode 1, CCR3 preloaded */
    TIM_CCER(T) = TIM_CCER_CC1E | TIM_CCER_CC1NE | TIM_CCER_CC2E | TIM_CCER_CC2NE |
                  TIM_CCER_CC3E | TIM_CCER_CC3NE;        /* CHx and CHxN enabled, active high */
}

static void tim1_break(void)
{
    /* One write (LOCK freezes DTG, BKE, BKP, AOE and CR2.OISx until reset; MOE stays
     * writable). OSSI = 1: with MOE = 0 the timer keeps driving the idle levels (both
     * switches off) instead of releasing the pins; OSSR = 1 likewise with MOE = 1. */
    TIM_BDTR(T) = (TIM1_BDTR_DTG << TIM_BDTR_DTG_SHIFT) | TIM_BDTR_LOCK_LEVEL1 |
                  /* cppcheck-suppress badBitmaskCheck ; BKP is 0 for BKIN active low (the default) */
                  TIM_BDTR_OSSI | TIM_BDTR_OSSR | TIM_BDTR_BKE |
                  (TIM1_BDTR_BKP << TIM_BDTR_BKP_SHIFT);
    TIM_SR(T) = ~TIM_SR_BIF;                             /* rc_w0: drop a BIF from before BKE; stays set if BKIN is active */
    TIM_DIER(T) = TIM_DIER_BIE;                          /* break interrupt */
}

void tim1_setup(void)
{
    rcc_enable(&RCC_APB2ENR, RCC_APB2ENR_TIM1EN);  /* TIM1 on APB2: 2 x PCLK2 = BOARD_TIM1_CLK_HZ */
    tim1_timebase();
    tim1_outputs();
    tim1_break();
    TIM_EGR(T) = TIM_EGR_UG;            /* load PSC, ARR, RCR and the CCR preloads now */
}

void tim1_start(void)
{
    TIM_CR1(T) |= TIM_CR1_CEN;          /* count: updates, conversions and control ISR begin */
}
