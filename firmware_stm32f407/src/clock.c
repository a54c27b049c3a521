/*
 * clock.c: system clock 168 MHz from the HSE crystal through the main PLL, and the
 * DWT cycle counter.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

/* PWR_CR.VOS resets to scale 1 on the STM32F405/407, which 168 MHz needs: not written. */

static void hse_start(void)
{
    RCC_CR |= RCC_CR_HSEON;                       /* start the crystal oscillator */
    while ((RCC_CR & RCC_CR_HSERDY) == 0u) {
        /* no time-out: without its clock the converter must not start */
    }
}

static void pll_start(void)
{
    uint32_t cfg = RCC_PLLCFGR & ~(RCC_PLLCFGR_PLLM_MASK | RCC_PLLCFGR_PLLN_MASK |
                                   RCC_PLLCFGR_PLLP_MASK | RCC_PLLCFGR_PLLQ_MASK);
    /* A field of the configuration may be 0 (PLLP /2 is 0b00): cppcheck's "operand equal to
     * zero" is about this configuration only. */
    /* cppcheck-suppress badBitmaskCheck */
    cfg |= (RCC_PLL_M << RCC_PLLCFGR_PLLM_SHIFT) | (RCC_PLL_N << RCC_PLLCFGR_PLLN_SHIFT) |
           (RCC_PLL_P_BITS << RCC_PLLCFGR_PLLP_SHIFT) | (RCC_PLL_Q << RCC_PLLCFGR_PLLQ_SHIFT) |
           RCC_PLLCFGR_PLLSRC;
    RCC_PLLCFGR = cfg;            /* HSE / M * N / P = SYSCLK, / Q = 48 MHz; reserved bits kept */
    RCC_CR |= RCC_CR_PLLON;       /* start the PLL */
    while ((RCC_CR & RCC_CR_PLLRDY) == 0u) {
    }
}

static void flash_setup(void)
{
    uint32_t acr = (FLASH_LATENCY_WS << FLASH_ACR_LATENCY_SHIFT) | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    /* the prefetch buffer on every revision that has a working one: all but revision A
     * (ES0182 lists the prefetch as not functional on A only). Without it the ART
     * accelerator refills a line on every miss: 49 % load instead of 29 % (bench) */
    if ((DBGMCU_IDCODE & DBGMCU_IDCODE_REV_ID_MASK) != DBGMCU_IDCODE_REV_ID_A) {
        acr |= FLASH_ACR_PRFTEN;
    }
    FLASH_ACR = acr;              /* wait states before the clock goes up; I- and D-cache on */
    while ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != (FLASH_LATENCY_WS << FLASH_ACR_LATENCY_SHIFT)) {
    }
}

void clock_setup(void)
{
    hse_start();
    pll_start();
    flash_setup();
    /* Bus prescalers before the switch, so APB1 never exceeds 42 MHz. TIM1 on APB2 runs at
     * twice PCLK2 when the APB2 prescaler is not 1: 2 x 84 = 168 MHz. */
    /* cppcheck-suppress badBitmaskCheck ; HPRE /1 is 0b0000: a zero field of this configuration */
    RCC_CFGR = (RCC_HPRE_BITS << RCC_CFGR_HPRE_SHIFT) | (RCC_PPRE1_BITS << RCC_CFGR_PPRE1_SHIFT) |
               (RCC_PPRE2_BITS << RCC_CFGR_PPRE2_SHIFT);
    RCC_CFGR |= RCC_CFGR_SW_PLL;  /* SYSCLK from the PLL */
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) {
    }
}

void cycle_counter_setup(void)
{
    DEMCR |= DEMCR_TRCENA;            /* power the DWT unit */
    DWT_CYCCNT = 0u;                  /* start from zero */
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;   /* count CPU cycles */
}

void delay_cycles(uint32_t cycles)
{
    const uint32_t t0 = DWT_CYCCNT;
    while ((uint32_t)(DWT_CYCCNT - t0) < cycles) {
    }
}

void debug_freeze_setup(void)
{
    /* With the core halted by a debugger: TIM1 stops (its outputs are disabled as if MOE
     * were cleared) and the watchdog stops instead of resetting the MCU. */
    DBGMCU_APB2_FZ |= DBGMCU_APB2_FZ_DBG_TIM1_STOP;  /* stop TIM1 in debug halt */
    DBGMCU_APB1_FZ |= DBGMCU_APB1_FZ_DBG_IWDG_STOP;  /* stop the IWDG in debug halt */
}
