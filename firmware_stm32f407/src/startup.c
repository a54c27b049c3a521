/*
 * startup.c: vector table and reset handler for the STM32F407VG.
 *
 * Every handler is a weak alias of Default_Handler; control.c overrides ADC_IRQHandler and
 * TIM1_BRK_TIM9_IRQHandler. The IRQ order (0..81) follows RM0090's vector table and is
 * checked against the SVD's interrupt numbers by tests/test_svd.py.
 */
#include <stdint.h>

#include "stm32f407_regs.h"

typedef void (*vector_t)(void);

/* Linker-script symbols (stm32f407vg.ld): addresses only, no objects behind them. Declared
 * as arrays of unknown size, and the loops below count words: comparing or subtracting
 * pointers to different objects (&_sdata < &_edata) is undefined in C. */
extern uint32_t _estack[], _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _sccmbss[], _eccmbss[];
int main(void);
void Reset_Handler(void);
void Default_Handler(void);

#define WEAK_DEFAULT __attribute__((weak, alias("Default_Handler")))
void NMI_Handler(void) WEAK_DEFAULT;
void HardFault_Handler(void) WEAK_DEFAULT;
void MemManage_Handler(void) WEAK_DEFAULT;
void BusFault_Handler(void) WEAK_DEFAULT;
void UsageFault_Handler(void) WEAK_DEFAULT;
void SVC_Handler(void) WEAK_DEFAULT;
void DebugMon_Handler(void) WEAK_DEFAULT;
void PendSV_Handler(void) WEAK_DEFAULT;
void SysTick_Handler(void) WEAK_DEFAULT;
void WWDG_IRQHandler(void) WEAK_DEFAULT;
void PVD_IRQHandler(void) WEAK_DEFAULT;
void TAMP_STAMP_IRQHandler(void) WEAK_DEFAULT;
void RTC_WKUP_IRQHandler(void) WEAK_DEFAULT;
void FLASH_IRQHandler(void) WEAK_DEFAULT;
void RCC_IRQHandler(void) WEAK_DEFAULT;
void EXTI0_IRQHandler(void) WEAK_DEFAULT;
void EXTI1_IRQHandler(void) WEAK_DEFAULT;
void EXTI2_IRQHandler(void) WEAK_DEFAULT;
void EXTI3_IRQHandler(void) WEAK_DEFAULT;
void EXTI4_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream0_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream1_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream2_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream3_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream4_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream5_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream6_IRQHandler(void) WEAK_DEFAULT;
void ADC_IRQHandler(void) WEAK_DEFAULT;
void CAN1_TX_IRQHandler(void) WEAK_DEFAULT;
void CAN1_RX0_IRQHandler(void) WEAK_DEFAULT;
void CAN1_RX1_IRQHandler(void) WEAK_DEFAULT;
void CAN1_SCE_IRQHandler(void) WEAK_DEFAULT;
void EXTI9_5_IRQHandler(void) WEAK_DEFAULT;
void TIM1_BRK_TIM9_IRQHandler(void) WEAK_DEFAULT;
void TIM1_UP_TIM10_IRQHandler(void) WEAK_DEFAULT;
void TIM1_TRG_COM_TIM11_IRQHandler(void) WEAK_DEFAULT;
void TIM1_CC_IRQHandler(void) WEAK_DEFAULT;
void TIM2_IRQHandler(void) WEAK_DEFAULT;
void TIM3_IRQHandler(void) WEAK_DEFAULT;
void TIM4_IRQHandler(void) WEAK_DEFAULT;
void I2C1_EV_IRQHandler(void) WEAK_DEFAULT;
void I2C1_ER_IRQHandler(void) WEAK_DEFAULT;
void I2C2_EV_IRQHandler(void) WEAK_DEFAULT;
void I2C2_ER_IRQHandler(void) WEAK_DEFAULT;
void SPI1_IRQHandler(void) WEAK_DEFAULT;
void SPI2_IRQHandler(void) WEAK_DEFAULT;
void USART1_IRQHandler(void) WEAK_DEFAULT;
void USART2_IRQHandler(void) WEAK_DEFAULT;
void USART3_IRQHandler(void) WEAK_DEFAULT;
void EXTI15_10_IRQHandler(void) WEAK_DEFAULT;
void RTC_Alarm_IRQHandler(void) WEAK_DEFAULT;
void OTG_FS_WKUP_IRQHandler(void) WEAK_DEFAULT;
void TIM8_BRK_TIM12_IRQHandler(void) WEAK_DEFAULT;
void TIM8_UP_TIM13_IRQHandler(void) WEAK_DEFAULT;
void TIM8_TRG_COM_TIM14_IRQHandler(void) WEAK_DEFAULT;
void TIM8_CC_IRQHandler(void) WEAK_DEFAULT;
void DMA1_Stream7_IRQHandler(void) WEAK_DEFAULT;
void FSMC_IRQHandler(void) WEAK_DEFAULT;
void SDIO_IRQHandler(void) WEAK_DEFAULT;
void TIM5_IRQHandler(void) WEAK_DEFAULT;
void SPI3_IRQHandler(void) WEAK_DEFAULT;
void UART4_IRQHandler(void) WEAK_DEFAULT;
void UART5_IRQHandler(void) WEAK_DEFAULT;
void TIM6_DAC_IRQHandler(void) WEAK_DEFAULT;
void TIM7_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream0_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream1_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream2_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream3_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream4_IRQHandler(void) WEAK_DEFAULT;
void ETH_IRQHandler(void) WEAK_DEFAULT;
void ETH_WKUP_IRQHandler(void) WEAK_DEFAULT;
void CAN2_TX_IRQHandler(void) WEAK_DEFAULT;
void CAN2_RX0_IRQHandler(void) WEAK_DEFAULT;
void CAN2_RX1_IRQHandler(void) WEAK_DEFAULT;
void CAN2_SCE_IRQHandler(void) WEAK_DEFAULT;
void OTG_FS_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream5_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream6_IRQHandler(void) WEAK_DEFAULT;
void DMA2_Stream7_IRQHandler(void) WEAK_DEFAULT;
void USART6_IRQHandler(void) WEAK_DEFAULT;
void I2C3_EV_IRQHandler(void) WEAK_DEFAULT;
void I2C3_ER_IRQHandler(void) WEAK_DEFAULT;
void OTG_HS_EP1_OUT_IRQHandler(void) WEAK_DEFAULT;
void OTG_HS_EP1_IN_IRQHandler(void) WEAK_DEFAULT;
void OTG_HS_WKUP_IRQHandler(void) WEAK_DEFAULT;
void OTG_HS_IRQHandler(void) WEAK_DEFAULT;
void DCMI_IRQHandler(void) WEAK_DEFAULT;
void CRYP_IRQHandler(void) WEAK_DEFAULT;
void HASH_RNG_IRQHandler(void) WEAK_DEFAULT;
void FPU_IRQHandler(void) WEAK_DEFAULT;

__attribute__((section(".isr_vector"), used))
const vector_t vector_table[16 + 82] = {
    (vector_t)(uintptr_t)_estack,  /* initial stack pointer */
    Reset_Handler,
    NMI_Handler,
    HardFault_Handler,
    MemManage_Handler,
    BusFault_Handler,
    UsageFault_Handler,
    0,  /* reserved */
    0,  /* reserved */
    0,  /* reserved */
    0,  /* reserved */
    SVC_Handler,
    DebugMon_Handler,
    0,  /* reserved */
    PendSV_Handler,
    SysTick_Handler,
    WWDG_IRQHandler,  /* IRQ 0 */
    PVD_IRQHandler,  /* IRQ 1 */
    TAMP_STAMP_IRQHandler,  /* IRQ 2 */
    RTC_WKUP_IRQHandler,  /* IRQ 3 */
    FLASH_IRQHandler,  /* IRQ 4 */
    RCC_IRQHandler,  /* IRQ 5 */
    EXTI0_IRQHandler,  /* IRQ 6 */
    EXTI1_IRQHandler,  /* IRQ 7 */
    EXTI2_IRQHandler,  /* IRQ 8 */
    EXTI3_IRQHandler,  /* IRQ 9 */
    EXTI4_IRQHandler,  /* IRQ 10 */
    DMA1_Stream0_IRQHandler,  /* IRQ 11 */
    DMA1_Stream1_IRQHandler,  /* IRQ 12 */
    DMA1_Stream2_IRQHandler,  /* IRQ 13 */
    DMA1_Stream3_IRQHandler,  /* IRQ 14 */
    DMA1_Stream4_IRQHandler,  /* IRQ 15 */
    DMA1_Stream5_IRQHandler,  /* IRQ 16 */
    DMA1_Stream6_IRQHandler,  /* IRQ 17 */
    ADC_IRQHandler,  /* IRQ 18 */
    CAN1_TX_IRQHandler,  /* IRQ 19 */
    CAN1_RX0_IRQHandler,  /* IRQ 20 */
    CAN1_RX1_IRQHandler,  /* IRQ 21 */
    CAN1_SCE_IRQHandler,  /* IRQ 22 */
    EXTI9_5_IRQHandler,  /* IRQ 23 */
    TIM1_BRK_TIM9_IRQHandler,  /* IRQ 24 */
    TIM1_UP_TIM10_IRQHandler,  /* IRQ 25 */
    TIM1_TRG_COM_TIM11_IRQHandler,  /* IRQ 26 */
    TIM1_CC_IRQHandler,  /* IRQ 27 */
    TIM2_IRQHandler,  /* IRQ 28 */
    TIM3_IRQHandler,  /* IRQ 29 */
    TIM4_IRQHandler,  /* IRQ 30 */
    I2C1_EV_IRQHandler,  /* IRQ 31 */
    I2C1_ER_IRQHandler,  /* IRQ 32 */
    I2C2_EV_IRQHandler,  /* IRQ 33 */
    I2C2_ER_IRQHandler,  /* IRQ 34 */
    SPI1_IRQHandler,  /* IRQ 35 */
    SPI2_IRQHandler,  /* IRQ 36 */
    USART1_IRQHandler,  /* IRQ 37 */
    USART2_IRQHandler,  /* IRQ 38 */
    USART3_IRQHandler,  /* IRQ 39 */
    EXTI15_10_IRQHandler,  /* IRQ 40 */
    RTC_Alarm_IRQHandler,  /* IRQ 41 */
    OTG_FS_WKUP_IRQHandler,  /* IRQ 42 */
    TIM8_BRK_TIM12_IRQHandler,  /* IRQ 43 */
    TIM8_UP_TIM13_IRQHandler,  /* IRQ 44 */
    TIM8_TRG_COM_TIM14_IRQHandler,  /* IRQ 45 */
    TIM8_CC_IRQHandler,  /* IRQ 46 */
    DMA1_Stream7_IRQHandler,  /* IRQ 47 */
    FSMC_IRQHandler,  /* IRQ 48 */
    SDIO_IRQHandler,  /* IRQ 49 */
    TIM5_IRQHandler,  /* IRQ 50 */
    SPI3_IRQHandler,  /* IRQ 51 */
    UART4_IRQHandler,  /* IRQ 52 */
    UART5_IRQHandler,  /* IRQ 53 */
    TIM6_DAC_IRQHandler,  /* IRQ 54 */
    TIM7_IRQHandler,  /* IRQ 55 */
    DMA2_Stream0_IRQHandler,  /* IRQ 56 */
    DMA2_Stream1_IRQHandler,  /* IRQ 57 */
    DMA2_Stream2_IRQHandler,  /* IRQ 58 */
    DMA2_Stream3_IRQHandler,  /* IRQ 59 */
    DMA2_Stream4_IRQHandler,  /* IRQ 60 */
    ETH_IRQHandler,  /* IRQ 61 */
    ETH_WKUP_IRQHandler,  /* IRQ 62 */
    CAN2_TX_IRQHandler,  /* IRQ 63 */
    CAN2_RX0_IRQHandler,  /* IRQ 64 */
    CAN2_RX1_IRQHandler,  /* IRQ 65 */
    CAN2_SCE_IRQHandler,  /* IRQ 66 */
    OTG_FS_IRQHandler,  /* IRQ 67 */
    DMA2_Stream5_IRQHandler,  /* IRQ 68 */
    DMA2_Stream6_IRQHandler,  /* IRQ 69 */
    DMA2_Stream7_IRQHandler,  /* IRQ 70 */
    USART6_IRQHandler,  /* IRQ 71 */
    I2C3_EV_IRQHandler,  /* IRQ 72 */
    I2C3_ER_IRQHandler,  /* IRQ 73 */
    OTG_HS_EP1_OUT_IRQHandler,  /* IRQ 74 */
    OTG_HS_EP1_IN_IRQHandler,  /* IRQ 75 */
    OTG_HS_WKUP_IRQHandler,  /* IRQ 76 */
    OTG_HS_IRQHandler,  /* IRQ 77 */
    DCMI_IRQHandler,  /* IRQ 78 */
    CRYP_IRQHandler,  /* IRQ 79 */
    HASH_RNG_IRQHandler,  /* IRQ 80 */
    FPU_IRQHandler,  /* IRQ 81 */
};

/* Words from start to end (two linker symbols of the same region). */
static uint32_t words(const uint32_t *start, const uint32_t *end)
{
    return (uint32_t)(((uintptr_t)end - (uintptr_t)start) / sizeof(uint32_t));
}

static void fill(uint32_t *dst, uint32_t n, uint32_t value)
{
    for (uint32_t k = 0u; k < n; k++) {
        dst[k] = value;
    }
}

void Reset_Handler(void)
{
    /* FPU first (CP10/CP11 full access), before any code that may touch FP registers. */
    SCB_CPACR |= SCB_CPACR_CP10_FULL | SCB_CPACR_CP11_FULL;  /* enable the FPU */
    __asm__ volatile ("dsb\n\tisb" ::: "memory");

    const uint32_t n_data = words(_sdata, _edata);
    for (uint32_t k = 0u; k < n_data; k++) {
        _sdata[k] = _sidata[k];                              /* .data from flash */
    }
    fill(_sbss, words(_sbss, _ebss), 0u);                    /* .bss */
    fill(_sccmbss, words(_sccmbss, _eccmbss), 0u);           /* .ccmbss (controller state) */

    (void)main();
    for (;;) {
    }
}

/* Unexpected interrupt or fault: switch the power stage off first (MOE = 0: outputs to
 * their idle level), then stop here; the watchdog resets the MCU. */
void Default_Handler(void)
{
    TIM_BDTR(TIM1_BASE) &= ~TIM_BDTR_MOE;                    /* outputs off */
    for (;;) {
    }
}
