/*
 * stm32f407_regs.h: the STM32F407 registers and bits this firmware uses, nothing more.
 *
 * Names follow RM0090 (peripheral_register_field). Register macros take the peripheral's
 * base address where there are several instances (GPIO, TIM, ADC); single peripherals
 * have fixed macros. Multi-bit fields come as _SHIFT and _MASK, named values as shifted
 * constants. Addresses and bit positions are checked against ST's SVD (STM32F40x.svd
 * v1.5) by tests/test_svd.py; the Cortex-M4 core registers at the end are not in the
 * SVD (ARMv7-M Architecture Reference Manual).
 */
#ifndef STM32F407_REGS_H
#define STM32F407_REGS_H

#include <stdint.h>

#define MMIO32(addr) (*(volatile uint32_t *)(addr))
#define MMIO8(addr)  (*(volatile uint8_t *)(addr))

/* --- base addresses ------------------------------------------------------------------ */
#define IWDG_BASE        0x40003000u
#define PWR_BASE         0x40007000u
#define TIM1_BASE        0x40010000u
#define ADC1_BASE        0x40012000u
#define ADC2_BASE        0x40012100u
#define ADC3_BASE        0x40012200u
#define ADC_COMMON_BASE  0x40012300u
#define GPIOA_BASE       0x40020000u
#define USART2_BASE      0x40004400u
#define USART3_BASE      0x40004800u
#define USART1_BASE      0x40011000u
#define USART6_BASE      0x40011400u
#define DMA1_BASE        0x40026000u
#define DMA2_BASE        0x40026400u
#define RCC_BASE         0x40023800u
#define FLASH_R_BASE     0x40023C00u
#define BKPSRAM_BASE     0x40024000u  /* 4 KiB backup SRAM (AHB1; RM0090 memory map) */
#define DBGMCU_BASE      0xE0042000u
#define NVIC_BASE        0xE000E000u

/* GPIO ports are 0x400 apart: A = 0, B = 1, ... (port index as in board_config.h). */
#define GPIO_PORT_BASE(n) (GPIOA_BASE + 0x400u * (n))

/* --- interrupt numbers (vector = 16 + IRQn) ------------------------------------------ */
#define ADC_IRQn            18u
#define TIM1_BRK_TIM9_IRQn  24u

/* --- RCC ----------------------------------------------------------------------------- */
#define RCC_CR       MMIO32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR  MMIO32(RCC_BASE + 0x04u)
#define RCC_CFGR     MMIO32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR  MMIO32(RCC_BASE + 0x30u)
#define RCC_APB1ENR  MMIO32(RCC_BASE + 0x40u)
#define RCC_APB2ENR  MMIO32(RCC_BASE + 0x44u)
#define RCC_CSR      MMIO32(RCC_BASE + 0x74u)

#define RCC_CR_HSEON   (1u << 16)
#define RCC_CR_HSERDY  (1u << 17)
#define RCC_CR_PLLON   (1u << 24)
#define RCC_CR_PLLRDY  (1u << 25)

#define RCC_PLLCFGR_PLLM_SHIFT  0u
#define RCC_PLLCFGR_PLLM_MASK   (0x3Fu << RCC_PLLCFGR_PLLM_SHIFT)
#define RCC_PLLCFGR_PLLN_SHIFT  6u
#define RCC_PLLCFGR_PLLN_MASK   (0x1FFu << RCC_PLLCFGR_PLLN_SHIFT)
#define RCC_PLLCFGR_PLLP_SHIFT  16u
#define RCC_PLLCFGR_PLLP_MASK   (0x3u << RCC_PLLCFGR_PLLP_SHIFT)
#define RCC_PLLCFGR_PLLSRC      (1u << 22)
#define RCC_PLLCFGR_PLLQ_SHIFT  24u
#define RCC_PLLCFGR_PLLQ_MASK   (0xFu << RCC_PLLCFGR_PLLQ_SHIFT)

#define RCC_CFGR_SW_SHIFT     0u
#define RCC_CFGR_SW_MASK      (0x3u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SW_PLL       (0x2u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SWS_SHIFT    2u
#define RCC_CFGR_SWS_MASK     (0x3u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_SWS_PLL      (0x2u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_HPRE_SHIFT   4u
#define RCC_CFGR_HPRE_MASK    (0xFu << RCC_CFGR_HPRE_SHIFT)
#define RCC_CFGR_PPRE1_SHIFT  10u
#define RCC_CFGR_PPRE1_MASK   (0x7u << RCC_CFGR_PPRE1_SHIFT)
#define RCC_CFGR_PPRE2_SHIFT  13u
#define RCC_CFGR_PPRE2_MASK   (0x7u << RCC_CFGR_PPRE2_SHIFT)

#define RCC_AHB1ENR_GPIOAEN  (1u << 0)
#define RCC_AHB1ENR_GPIOBEN  (1u << 1)
#define RCC_AHB1ENR_GPIOCEN  (1u << 2)
#define RCC_AHB1ENR_GPIODEN  (1u << 3)
#define RCC_AHB1ENR_GPIOEEN  (1u << 4)
#define RCC_AHB1ENR_DMA1EN   (1u << 21)
#define RCC_AHB1ENR_DMA2EN   (1u << 22)
#define RCC_AHB1ENR_BKPSRAMEN  (1u << 18)

#define RCC_APB1ENR_USART2EN  (1u << 17)
#define RCC_APB1ENR_USART3EN  (1u << 18)
#define RCC_APB1ENR_PWREN  (1u << 28)

/* reset flags: set by the hardware, cleared only by RMVF (or a power-on reset) */
#define RCC_CSR_RMVF      (1u << 24)
#define RCC_CSR_BORRSTF   (1u << 25)
#define RCC_CSR_PINRSTF   (1u << 26)  /* NRST pin (also set by every internal reset source) */
#define RCC_CSR_PORRSTF   (1u << 27)
#define RCC_CSR_SFTRSTF   (1u << 28)  /* SCB_AIRCR.SYSRESETREQ */
#define RCC_CSR_IWDGRSTF  (1u << 29)
#define RCC_CSR_WWDGRSTF  (1u << 30)

#define RCC_APB2ENR_TIM1EN  (1u << 0)
#define RCC_APB2ENR_USART1EN  (1u << 4)
#define RCC_APB2ENR_USART6EN  (1u << 5)
#define RCC_APB2ENR_ADC1EN  (1u << 8)
#define RCC_APB2ENR_ADC2EN  (1u << 9)
#define RCC_APB2ENR_ADC3EN  (1u << 10)

/* --- PWR: backup-domain write access ----------------------------------------------- */
#define PWR_CR   MMIO32(PWR_BASE + 0x00u)
#define PWR_CR_DBP  (1u << 8)  /* disable the backup-domain write protection */

/* --- FLASH interface ----------------------------------------------------------------- */
#define FLASH_ACR  MMIO32(FLASH_R_BASE + 0x00u)

#define FLASH_ACR_LATENCY_SHIFT  0u
#define FLASH_ACR_LATENCY_MASK   (0x7u << FLASH_ACR_LATENCY_SHIFT)
#define FLASH_ACR_PRFTEN         (1u << 8)
#define FLASH_ACR_ICEN           (1u << 9)
#define FLASH_ACR_DCEN           (1u << 10)

/* --- DBGMCU -------------------------------------------------------------------------- */
#define DBGMCU_IDCODE   MMIO32(DBGMCU_BASE + 0x00u)
#define DBGMCU_APB1_FZ  MMIO32(DBGMCU_BASE + 0x08u)
#define DBGMCU_APB2_FZ  MMIO32(DBGMCU_BASE + 0x0Cu)

#define DBGMCU_IDCODE_REV_ID_SHIFT      16u
#define DBGMCU_IDCODE_REV_ID_MASK       (0xFFFFu << DBGMCU_IDCODE_REV_ID_SHIFT)
#define DBGMCU_IDCODE_REV_ID_A          (0x1000u << DBGMCU_IDCODE_REV_ID_SHIFT)
#define DBGMCU_IDCODE_REV_ID_Z          (0x1001u << DBGMCU_IDCODE_REV_ID_SHIFT)
#define DBGMCU_APB1_FZ_DBG_IWDG_STOP    (1u << 12)
#define DBGMCU_APB2_FZ_DBG_TIM1_STOP    (1u << 0)

/* --- GPIO ---------------------------------------------------------------------------- */
#define GPIO_MODER(base)    MMIO32((base) + 0x00u)
#define GPIO_OSPEEDR(base)  MMIO32((base) + 0x08u)
#define GPIO_PUPDR(base)    MMIO32((base) + 0x0Cu)
#define GPIO_IDR(base)      MMIO32((base) + 0x10u)
#define GPIO_AFRL(base)     MMIO32((base) + 0x20u)
#define GPIO_AFRH(base)     MMIO32((base) + 0x24u)

#define GPIO_MODER_MODER_SHIFT(n)      (2u * (n))  /* OSPEEDR and PUPDR: same layout */
#define GPIO_OSPEEDR_OSPEEDR_SHIFT(n)  (2u * (n))
#define GPIO_PUPDR_PUPDR_SHIFT(n)      (2u * (n))
#define GPIO_AFRL_AFRL_SHIFT(n)        (4u * (n))         /* pins 0..7 */
#define GPIO_AFRH_AFRH_SHIFT(n)        (4u * ((n) - 8u))  /* pins 8..15 */

/* field values (2-bit MODERy, OSPEEDRy, PUPDRy; 4-bit AFRLy/AFRHy) */
#define GPIO_MODE_INPUT    0x0u
#define GPIO_MODE_AF       0x2u
#define GPIO_MODE_ANALOG   0x3u
#define GPIO_OSPEED_HIGH   0x2u
#define GPIO_PUPD_NONE     0x0u
#define GPIO_PUPD_UP       0x1u
#define GPIO_PUPD_DOWN     0x2u
#define GPIO_AF1           0x1u  /* TIM1/TIM2 */
#define GPIO_AF7           0x7u  /* USART1..3 */
#define GPIO_AF8           0x8u  /* USART6, UART4/5 */

/* --- TIM1 (advanced-control timer) --------------------------------------------------- */
#define TIM_CR1(base)    MMIO32((base) + 0x00u)
#define TIM_CR2(base)    MMIO32((base) + 0x04u)
#define TIM_DIER(base)   MMIO32((base) + 0x0Cu)
#define TIM_SR(base)     MMIO32((base) + 0x10u)
#define TIM_EGR(base)    MMIO32((base) + 0x14u)
#define TIM_CCMR1(base)  MMIO32((base) + 0x18u)
#define TIM_CCMR2(base)  MMIO32((base) + 0x1Cu)
#define TIM_CCER(base)   MMIO32((base) + 0x20u)
#define TIM_PSC(base)    MMIO32((base) + 0x28u)
#define TIM_ARR(base)    MMIO32((base) + 0x2Cu)
#define TIM_RCR(base)    MMIO32((base) + 0x30u)
#define TIM_CCR1(base)   MMIO32((base) + 0x34u)
#define TIM_CCR2(base)   MMIO32((base) + 0x38u)
#define TIM_CCR3(base)   MMIO32((base) + 0x3Cu)
#define TIM_BDTR(base)   MMIO32((base) + 0x44u)

#define TIM_CR1_CEN           (1u << 0)
#define TIM_CR1_CMS_SHIFT     5u
#define TIM_CR1_CMS_MASK      (0x3u << TIM_CR1_CMS_SHIFT)
#define TIM_CR1_CMS_CENTER1   (0x1u << TIM_CR1_CMS_SHIFT)
#define TIM_CR1_ARPE          (1u << 7)

#define TIM_CR2_MMS_SHIFT  4u
#define TIM_CR2_MMS_MASK   (0x7u << TIM_CR2_MMS_SHIFT)

#define TIM_DIER_BIE  (1u << 7)
#define TIM_SR_BIF    (1u << 7)
#define TIM_EGR_UG    (1u << 0)

#define TIM_CCMR1_OC1PE       (1u << 3)
#define TIM_CCMR1_OC1M_SHIFT  4u
#define TIM_CCMR1_OC1M_MASK   (0x7u << TIM_CCMR1_OC1M_SHIFT)
#define TIM_CCMR1_OC1M_PWM1   (0x6u << TIM_CCMR1_OC1M_SHIFT)
#define TIM_CCMR1_OC2PE       (1u << 11)
#define TIM_CCMR1_OC2M_SHIFT  12u
#define TIM_CCMR1_OC2M_MASK   (0x7u << TIM_CCMR1_OC2M_SHIFT)
#define TIM_CCMR1_OC2M_PWM1   (0x6u << TIM_CCMR1_OC2M_SHIFT)
#define TIM_CCMR2_OC3PE       (1u << 3)
#define TIM_CCMR2_OC3M_SHIFT  4u
#define TIM_CCMR2_OC3M_MASK   (0x7u << TIM_CCMR2_OC3M_SHIFT)
#define TIM_CCMR2_OC3M_PWM1   (0x6u << TIM_CCMR2_OC3M_SHIFT)

#define TIM_CCER_CC1E   (1u << 0)
#define TIM_CCER_CC1NE  (1u << 2)
#define TIM_CCER_CC2E   (1u << 4)
#define TIM_CCER_CC2NE  (1u << 6)
#define TIM_CCER_CC3E   (1u << 8)
#define TIM_CCER_CC3NE  (1u << 10)

#define TIM_BDTR_DTG_SHIFT    0u
#define TIM_BDTR_DTG_MASK     (0xFFu << TIM_BDTR_DTG_SHIFT)
#define TIM_BDTR_LOCK_SHIFT   8u
#define TIM_BDTR_LOCK_MASK    (0x3u << TIM_BDTR_LOCK_SHIFT)
#define TIM_BDTR_LOCK_LEVEL1  (0x1u << TIM_BDTR_LOCK_SHIFT)
#define TIM_BDTR_OSSI         (1u << 10)
#define TIM_BDTR_OSSR         (1u << 11)
#define TIM_BDTR_BKE          (1u << 12)
#define TIM_BDTR_BKP_SHIFT    13u
#define TIM_BDTR_MOE          (1u << 15)

/* --- USART1/2/3/6 (the operator link; which one: board_config.h) ---------------------- */
#define USART_SR(base)   MMIO32((base) + 0x00u)
#define USART_DR(base)   MMIO32((base) + 0x04u)
#define USART_BRR(base)  MMIO32((base) + 0x08u)
#define USART_CR1(base)  MMIO32((base) + 0x0Cu)
#define USART_CR2(base)  MMIO32((base) + 0x10u)
#define USART_CR3(base)  MMIO32((base) + 0x14u)

#define USART_SR_PE    (1u << 0)
#define USART_SR_FE    (1u << 1)
#define USART_SR_NF    (1u << 2)
#define USART_SR_ORE   (1u << 3)
#define USART_SR_RXNE  (1u << 5)
#define USART_SR_TC    (1u << 6)
#define USART_SR_TXE   (1u << 7)

#define USART_CR1_RE      (1u << 2)
#define USART_CR1_TE      (1u << 3)
#define USART_CR1_RXNEIE  (1u << 5)
#define USART_CR1_TXEIE   (1u << 7)
#define USART_CR1_UE      (1u << 13)
#define USART_CR3_DMAR    (1u << 6)

/* --- DMA1/2: stream n's registers (n = 0..7); the bits named after stream 0's, the same
 * in every stream ------------------------------------------------------------------------- */
#define DMA_SCR(base, n)    MMIO32((base) + 0x10u + 0x18u * (n))
#define DMA_SNDTR(base, n)  MMIO32((base) + 0x14u + 0x18u * (n))
#define DMA_SPAR(base, n)   MMIO32((base) + 0x18u + 0x18u * (n))
#define DMA_SM0AR(base, n)  MMIO32((base) + 0x1Cu + 0x18u * (n))

#define DMA_S0CR_EN           (1u << 0)
#define DMA_S0CR_CIRC         (1u << 8)
#define DMA_S0CR_MINC         (1u << 10)
#define DMA_S0CR_PL_SHIFT     16u
#define DMA_S0CR_CHSEL_SHIFT  25u

/* --- ADC1..3 and the common registers ------------------------------------------------ */
#define ADC_SR(base)     MMIO32((base) + 0x00u)
#define ADC_CR1(base)    MMIO32((base) + 0x04u)
#define ADC_CR2(base)    MMIO32((base) + 0x08u)
#define ADC_SMPR1(base)  MMIO32((base) + 0x0Cu)
#define ADC_SMPR2(base)  MMIO32((base) + 0x10u)
#define ADC_JSQR(base)   MMIO32((base) + 0x38u)
/* JDRn, n = 1..4: result of the n-th conversion of the injected sequence */
#define ADC_JDR(base, n) MMIO32((base) + 0x3Cu + 4u * ((n) - 1u))
#define ADC_CCR          MMIO32(ADC_COMMON_BASE + 0x04u)

#define ADC_SR_JEOC   (1u << 2)
#define ADC_SR_JSTRT  (1u << 3)

#define ADC_CR1_JEOCIE     (1u << 7)
#define ADC_CR1_SCAN       (1u << 8)

#define ADC_CR2_ADON            (1u << 0)
#define ADC_CR2_JEXTSEL_SHIFT   16u
#define ADC_CR2_JEXTSEL_MASK    (0xFu << ADC_CR2_JEXTSEL_SHIFT)
#define ADC_CR2_JEXTEN_SHIFT    20u
#define ADC_CR2_JEXTEN_MASK     (0x3u << ADC_CR2_JEXTEN_SHIFT)
#define ADC_CR2_JEXTEN_RISING   (0x1u << ADC_CR2_JEXTEN_SHIFT)

#define ADC_CCR_MULTI_SHIFT         0u
#define ADC_CCR_MULTI_MASK          (0x1Fu << ADC_CCR_MULTI_SHIFT)
#define ADC_CCR_MULTI_TRIPLE_INJ    (0x15u << ADC_CCR_MULTI_SHIFT)  /* 10101: injected simultaneous only */
#define ADC_CCR_ADCPRE_SHIFT        16u
#define ADC_CCR_ADCPRE_MASK         (0x3u << ADC_CCR_ADCPRE_SHIFT)

/* --- IWDG ---------------------------------------------------------------------------- */
#define IWDG_KR   MMIO32(IWDG_BASE + 0x00u)
#define IWDG_PR   MMIO32(IWDG_BASE + 0x04u)
#define IWDG_RLR  MMIO32(IWDG_BASE + 0x08u)
#define IWDG_SR   MMIO32(IWDG_BASE + 0x0Cu)

#define IWDG_KR_KEY_RELOAD  0xAAAAu
#define IWDG_KR_KEY_UNLOCK  0x5555u  /* write access to PR and RLR */
#define IWDG_KR_KEY_START   0xCCCCu
#define IWDG_SR_PVU         (1u << 0)
#define IWDG_SR_RVU         (1u << 1)

/* --- NVIC (4 priority bits, in the upper nibble of each IPR byte) -------------------- */
#define NVIC_ISER(n)    MMIO32(NVIC_BASE + 0x100u + 4u * (n))
#define NVIC_IPR(irq)   MMIO8(NVIC_BASE + 0x400u + (irq))

/* --- Cortex-M4 core registers (not in the SVD; ARMv7-M ARM) -------------------------- */
#define SCB_CPACR        MMIO32(0xE000ED88u)
#define SCB_CPACR_CP10_FULL  (0x3u << 20)
#define SCB_CPACR_CP11_FULL  (0x3u << 22)
#define SCB_ICSR         MMIO32(0xE000ED04u)
#define SCB_ICSR_PENDSVSET    (1u << 28)       /* pend PendSV */
#define SCB_SHPR3        MMIO32(0xE000ED20u)   /* bits 23:16: PendSV's priority */
#define SCB_SHPR3_PRI_14_SHIFT 16u
#define SCB_AIRCR        MMIO32(0xE000ED0Cu)
#define SCB_AIRCR_VECTKEY     (0x05FAu << 16)  /* write key */
#define SCB_AIRCR_SYSRESETREQ (1u << 2)        /* system reset request */
#define DEMCR            MMIO32(0xE000EDFCu)
#define DEMCR_TRCENA     (1u << 24)
#define DWT_CTRL         MMIO32(0xE0001000u)
#define DWT_CTRL_CYCCNTENA   (1u << 0)
#define DWT_CYCCNT       MMIO32(0xE0001004u)

#endif /* STM32F407_REGS_H */
