/*
 * link_uart.c: the operator link's USART (board_config.h: which one, its pins, divider and
 * receive DMA stream), 8N1.
 *
 * Reception by DMA, in circular mode into rx_buf: a byte takes 1820 CPU cycles at 921600
 * baud, less than the control ISR's worst case (the static bound, 1943 cycles at zero wait
 * states; more from flash), so an interrupt below the control ISR could not empty the one-byte
 * data register in time (an overrun, the frame lost). The DMA moves each byte within a few
 * cycles whatever runs. The main loop reads from rx_tail up to where the DMA has written
 * (RX_SIZE - NDTR); 256 bytes are 2.8 ms of the line, and the main loop passes every control
 * period.
 *
 * Transmission by the USART's own interrupt at the lowest priority in use (below the control
 * and break interrupts): bytes from tx_buf while TXE; a late interrupt only delays the line.
 * tx_buf has one writer per index (the main loop the head, the interrupt the tail): no
 * critical section. Framing or noise errors are counted in fw_link_uart; the frame's CRC
 * rejects what they break.
 */
#include "board_config.h"
#include "firmware.h"
#include "stm32f407_regs.h"

#define PRIO_LINK 0xC0u        /* below PRIO_CONTROL (0x10) and PRIO_BREAK (0x00): transmission only */
#define RX_SIZE 256u           /* powers of two */
#define TX_SIZE 512u
#define U LINK_USART_BASE

static volatile uint8_t rx_buf[RX_SIZE];     /* written by the DMA */
static uint8_t tx_buf[TX_SIZE];
static uint32_t rx_tail;                     /* the main loop's read position */
static volatile uint32_t tx_head, tx_tail;   /* head: the main loop writes; tail: the interrupt */
volatile fw_link_uart_t fw_link_uart;

#define BARRIER() __asm__ volatile ("" ::: "memory")

void link_uart_setup(void)
{
    rcc_enable(&LINK_RCC_ENR, LINK_RCC_BIT);           /* the USART's clock (the pins: gpio_setup) */
    rcc_enable(&RCC_AHB1ENR, LINK_DMA_RCC_BIT);        /* its receive DMA's */
    USART_CR1(U) = 0u;
    USART_CR2(U) = 0u;                                 /* 1 stop bit */
    USART_CR3(U) = USART_CR3_DMAR;                     /* the receiver's bytes to the DMA */
    USART_BRR(U) = LINK_USART_BRR;                     /* 16x oversampling */
    /* the stream: peripheral to memory, bytes, memory increment, circular over rx_buf */
    DMA_SCR(LINK_DMA_BASE, LINK_DMA_STREAM) = 0u;
    DMA_SPAR(LINK_DMA_BASE, LINK_DMA_STREAM) = (uint32_t)&USART_DR(U);
    DMA_SM0AR(LINK_DMA_BASE, LINK_DMA_STREAM) = (uint32_t)rx_buf;
    DMA_SNDTR(LINK_DMA_BASE, LINK_DMA_STREAM) = RX_SIZE;
    DMA_SCR(LINK_DMA_BASE, LINK_DMA_STREAM) = (LINK_DMA_CHANNEL << DMA_S0CR_CHSEL_SHIFT) |
                                              (2u << DMA_S0CR_PL_SHIFT) | DMA_S0CR_MINC | DMA_S0CR_CIRC;
    DMA_SCR(LINK_DMA_BASE, LINK_DMA_STREAM) |= DMA_S0CR_EN;
    USART_CR1(U) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE;  /* 8 bits, no parity */
    NVIC_IPR(LINK_USART_IRQn) = PRIO_LINK;
    NVIC_ISER(LINK_USART_IRQn / 32u) = 1u << (LINK_USART_IRQn % 32u);
}

void LINK_IRQ_HANDLER(void)
{
    const uint32_t sr = USART_SR(U);
    if ((sr & (USART_SR_ORE | USART_SR_FE | USART_SR_NF | USART_SR_PE)) != 0u) {
        fw_link_uart.rx_errors++;                      /* counted; the DMA has taken the byte */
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
    /* where the DMA writes next: NDTR counts down from RX_SIZE and reloads at the end */
    const uint32_t head = (RX_SIZE - DMA_SNDTR(LINK_DMA_BASE, LINK_DMA_STREAM)) & (RX_SIZE - 1u);
    uint32_t n = 0u, t = rx_tail;
    while (t != head && n < max) {
        out[n++] = rx_buf[t];
        t = (t + 1u) & (RX_SIZE - 1u);
    }
    rx_tail = t;
    fw_link_uart.rx_bytes += n;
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
