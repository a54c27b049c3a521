/*
 * link_uart.c: the operator link's USART (board_config.h: which one, its pins and divider),
 * 8N1, driven by its own interrupt at the lowest priority in use, below the control and
 * break interrupts: it never delays the control ISR by more than the core's preemption.
 *
 * Received bytes go into rx_buf, bytes to send come from tx_buf. Each ring has one
 * writer and one reader (the interrupt and the main loop), each index is written by one
 * side only, so neither side needs a critical section. Overruns (a byte lost in the
 * USART because the interrupt was late), a full receive ring and framing or noise
 * errors are counted in fw_link_uart; the frame's CRC rejects whatever such a loss breaks.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

#define PRIO_LINK 0xC0u        /* below PRIO_CONTROL (0x10) and PRIO_BREAK (0x00) */
#define RX_SIZE 256u           /* powers of two */
#define TX_SIZE 512u
#define U LINK_USART_BASE

static uint8_t rx_buf[RX_SIZE];
static uint8_t tx_buf[TX_SIZE];
static volatile uint32_t rx_head, rx_tail;   /* head: the interrupt writes; tail: the main loop */
static volatile uint32_t tx_head, tx_tail;   /* head: the main loop writes; tail: the interrupt */
volatile fw_link_uart_t fw_link_uart;

#define BARRIER() __asm__ volatile ("" ::: "memory")

void link_uart_setup(void)
{
    rcc_enable(&LINK_RCC_ENR, LINK_RCC_BIT);           /* the USART's clock (the pins: gpio_setup) */
    USART_CR1(U) = 0u;
    USART_CR2(U) = 0u;                                 /* 1 stop bit */
    USART_CR3(U) = 0u;                                 /* no flow control, no DMA */
    USART_BRR(U) = LINK_USART_BRR;                     /* 16x oversampling */
    USART_CR1(U) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;  /* 8 bits, no parity */
    NVIC_IPR(LINK_USART_IRQn) = PRIO_LINK;
    NVIC_ISER(LINK_USART_IRQn / 32u) = 1u << (LINK_USART_IRQn % 32u);
}

void LINK_IRQ_HANDLER(void)
{
    const uint32_t sr = USART_SR(U);
    if ((sr & (USART_SR_RXNE | USART_SR_ORE | USART_SR_FE | USART_SR_NF | USART_SR_PE)) != 0u) {
        const uint8_t b = (uint8_t)USART_DR(U);         /* SR then DR: clears RXNE and the error flags */
        if ((sr & USART_SR_ORE) != 0u) {
            fw_link_uart.rx_overruns++;
        }
        if ((sr & (USART_SR_FE | USART_SR_NF | USART_SR_PE)) != 0u) {
            fw_link_uart.rx_errors++;
        }
        const uint32_t h = rx_head, next = (h + 1u) & (RX_SIZE - 1u);
        if (next == rx_tail) {
            fw_link_uart.rx_dropped++;                 /* the main loop is behind: the ring is full */
        } else {
            rx_buf[h] = b;
            BARRIER();
            rx_head = next;
        }
    }
    if ((USART_CR1(U) & USART_CR1_TXEIE) != 0u && (sr & USART_SR_TXE) != 0u) {
        const uint32_t t = tx_tail;
        if (t != tx_head) {
            USART_DR(U) = tx_buf[t];
            tx_tail = (t + 1u) & (TX_SIZE - 1u);
            fw_link_uart.tx_bytes++;
        } else {
            /* nothing left: TXE off. The main loop's read-modify-write of CR1 may set it
             * again after this (it had read CR1 before): one more interrupt finds the ring
             * empty and clears it, nothing is lost. */
            USART_CR1(U) &= ~USART_CR1_TXEIE;
        }
    }
}

uint32_t link_uart_read(uint8_t *out, uint32_t max)
{
    uint32_t n = 0u, t = rx_tail;
    const uint32_t h = rx_head;
    BARRIER();
    while (t != h && n < max) {
        out[n++] = rx_buf[t];
        t = (t + 1u) & (RX_SIZE - 1u);
    }
    BARRIER();
    rx_tail = t;
    return n;
}

uint32_t link_uart_tx_free(void)
{
    return (tx_tail - tx_head - 1u) & (TX_SIZE - 1u);
}

int link_uart_write(const uint8_t *p, uint32_t n)
{
    if (n > link_uart_tx_free()) {
        return 0;                                       /* all or nothing: a frame is never cut */
    }
    uint32_t h = tx_head;
    for (uint32_t k = 0u; k < n; k++) {
        tx_buf[h] = p[k];
        h = (h + 1u) & (TX_SIZE - 1u);
    }
    BARRIER();
    tx_head = h;
    USART_CR1(U) |= USART_CR1_TXEIE;                    /* the interrupt sends it */
    return 1;
}
