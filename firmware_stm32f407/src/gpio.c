/*
 * gpio.c: hand the pins to their peripherals: the ADC inputs in analog mode, BKIN and the
 * TIM1 outputs on AF1, the operator enable input with its pull, the link's USART pins.
 * gpio_pwm_setup() runs after tim1_setup(), so the outputs leave their reset (input)
 * state already driven to the idle level.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

#define N_PORTS 5u  /* A..E on the LQFP100 */

static const uint16_t pwm_mask[N_PORTS] = {
    BOARD_GPIOA_PWM_MASK, BOARD_GPIOB_PWM_MASK, BOARD_GPIOC_PWM_MASK,
    BOARD_GPIOD_PWM_MASK, BOARD_GPIOE_PWM_MASK,
};
static const uint16_t analog_mask[N_PORTS] = {
    BOARD_GPIOA_ANALOG_MASK, BOARD_GPIOB_ANALOG_MASK, BOARD_GPIOC_ANALOG_MASK,
    BOARD_GPIOD_ANALOG_MASK, BOARD_GPIOE_ANALOG_MASK,
};

/* reg with the 2-bit field of every pin in mask replaced by v (MODER, OSPEEDR and PUPDR
 * share this layout) */
static uint32_t set2(uint32_t reg, uint32_t mask, uint32_t v)
{
    for (uint32_t n = 0u; n < 16u; n++) {
        if ((mask >> n) & 1u) {
            reg = (reg & ~(0x3u << GPIO_MODER_MODER_SHIFT(n))) | (v << GPIO_MODER_MODER_SHIFT(n));
        }
    }
    return reg;
}

static void gpio_alternate(uint32_t port, uint32_t mask, uint32_t pupd, uint32_t af)
{
    uint32_t afrl = GPIO_AFRL(port), afrh = GPIO_AFRH(port);
    for (uint32_t n = 0u; n < 16u; n++) {
        if (((mask >> n) & 1u) && n < 8u) {
            afrl = (afrl & ~(0xFu << GPIO_AFRL_AFRL_SHIFT(n))) | (af << GPIO_AFRL_AFRL_SHIFT(n));
        } else if ((mask >> n) & 1u) {
            afrh = (afrh & ~(0xFu << GPIO_AFRH_AFRH_SHIFT(n))) | (af << GPIO_AFRH_AFRH_SHIFT(n));
        }
    }
    GPIO_AFRL(port) = afrl;                                       /* AF1 = TIM1, AF7/8 = USART (pins 0..7) */
    GPIO_AFRH(port) = afrh;                                       /* (pins 8..15) */
    GPIO_OSPEEDR(port) = set2(GPIO_OSPEEDR(port), mask, GPIO_OSPEED_HIGH); /* sharp edges */
    GPIO_PUPDR(port) = set2(GPIO_PUPDR(port), mask, pupd);       /* pull as requested */
    GPIO_MODER(port) = set2(GPIO_MODER(port), mask, GPIO_MODE_AF); /* last: pins switch to the peripheral */
}

void gpio_setup(void)
{
    rcc_enable(&RCC_AHB1ENR, RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN | RCC_AHB1ENR_GPIOCEN |
                             RCC_AHB1ENR_GPIODEN | RCC_AHB1ENR_GPIOEEN);   /* clock ports A..E */
    for (uint32_t p = 0u; p < N_PORTS; p++) {
        const uint32_t port = GPIO_PORT_BASE(p);
        GPIO_MODER(port) = set2(GPIO_MODER(port), analog_mask[p], GPIO_MODE_ANALOG); /* ADC inputs */
    }
    /* BKIN before TIM1 enables the break: its level must be valid by then. The TLC372
     * output is open drain; the weak pull holds the inactive level when nothing pulls
     * (the board's own pull-up is what makes the edge fast). */
    gpio_alternate(GPIO_PORT_BASE(BOARD_BKIN_PORT), 1u << BOARD_BKIN_PIN,
                   TIM1_BDTR_BKP ? GPIO_PUPD_DOWN : GPIO_PUPD_UP, GPIO_AF1);
    /* The enable input: pulled to its inactive level, so an open wire means disabled. */
    const uint32_t en = GPIO_PORT_BASE(BOARD_ENABLE_PORT);
    GPIO_PUPDR(en) = set2(GPIO_PUPDR(en), 1u << BOARD_ENABLE_PIN,
                          BOARD_ENABLE_ACTIVE_HIGH ? GPIO_PUPD_DOWN : GPIO_PUPD_UP);
    GPIO_MODER(en) = set2(GPIO_MODER(en), 1u << BOARD_ENABLE_PIN, GPIO_MODE_INPUT);  /* input (the reset state) */
    /* The operator link: TX push-pull, RX with a pull-up (an open wire idles high: no
     * false start bits). */
    gpio_alternate(GPIO_PORT_BASE(LINK_TX_PORT), 1u << LINK_TX_PIN, GPIO_PUPD_NONE, LINK_AF);
    gpio_alternate(GPIO_PORT_BASE(LINK_RX_PORT), 1u << LINK_RX_PIN, GPIO_PUPD_UP, LINK_AF);
}

void gpio_pwm_setup(void)
{
    for (uint32_t p = 0u; p < N_PORTS; p++) {
        gpio_alternate(GPIO_PORT_BASE(p), pwm_mask[p], GPIO_PUPD_NONE, GPIO_AF1);  /* TIM1 CHx/CHxN */
    }
}
