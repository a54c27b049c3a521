"""The operator link's USART in the emulation: its registers and the serial line.

``UartModel`` gives the USART registers (RM0090 30.6) the behaviour the firmware's
driver (``link_uart.c``) relies on; the line moves one byte each way per byte time
(10 bits at the configured rate, :attr:`byte_cycles` CPU cycles):

* ``SR``: ``TXE`` (the transmit data register is empty), ``TC``, ``RXNE`` (a byte
  received), ``ORE`` (a byte arrived while ``RXNE`` was still set: it is lost, as on
  the chip); reading ``DR`` takes the received byte and clears ``RXNE`` and ``ORE``;
* ``DR`` written: the byte waits in the transmit data register (``TXE`` clear) and goes
  out on the line at the next byte time, to :attr:`sent` (and ``on_tx``);
* ``BRR``, ``CR1``-``CR3``: plain registers; with ``CR1.UE`` clear nothing moves;
* the interrupt is pending while ``RXNEIE`` and (``RXNE`` or ``ORE``), or ``TXEIE``
  and ``TXE``;
* with ``CR3.DMAR`` and the receive DMA stream enabled (:meth:`attach_dma`: its ``SxCR.EN``,
  ``SxNDTR``, ``SxM0AR``, memory increment, circular), a received byte goes to memory at
  once (``M0AR + size - NDTR``), ``NDTR`` counts down and reloads at 0 in circular mode:
  the stream as RM0090 10.3 describes it for a peripheral-to-memory byte transfer.

Bytes for the MCU are queued with :meth:`feed` (thread-safe: a host thread writes
while the emulation runs).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable

__all__ = ["UartModel"]

SR, DR, BRR, CR1, CR2, CR3 = 0x00, 0x04, 0x08, 0x0C, 0x10, 0x14
SR_ORE, SR_RXNE, SR_TC, SR_TXE = 1 << 3, 1 << 5, 1 << 6, 1 << 7
CR1_RXNEIE, CR1_TXEIE, CR1_UE = 1 << 5, 1 << 7, 1 << 13
CR3_DMAR = 1 << 6
DMA_EN, DMA_CIRC, DMA_MINC = 1 << 0, 1 << 8, 1 << 10


class UartModel:
    """One USART at ``base``; ``byte_cycles``: CPU cycles per byte on the line."""

    SIZE = 0x1C

    def __init__(self, base: int, byte_cycles: float, on_tx: Callable[[bytes], None] | None = None):
        self.base = base
        self.byte_cycles = float(byte_cycles)
        self.on_tx = on_tx
        self._lock = threading.Lock()
        self._line_in: deque[int] = deque()      # bytes on the wire towards the MCU
        self.sent = bytearray()                   #: every byte the MCU has sent
        self.overruns = 0                         #: bytes lost to ORE
        self._dma = None
        self._dma_size = None
        self.reset()

    def attach_dma(self, regs: dict, stream_base: int, write: Callable[[int, int], None]) -> None:
        """The receive DMA stream whose registers (``SxCR`` at ``stream_base``, ``SxNDTR``,
        ``SxM0AR``) live in the register file ``regs``; ``write(address, byte)`` stores to memory."""
        self._dma = (regs, stream_base, write)
        self._dma_size = None

    def _dma_take(self, b: int) -> bool:
        """A received byte through the DMA; False when the DMA does not take it."""
        if self._dma is None or not self.regs[CR3] & CR3_DMAR:
            return False
        regs, sb, write = self._dma
        cr = regs.v.get(sb, 0)
        if not cr & DMA_EN:
            return False
        ndtr = regs.v.get(sb + 4, 0) & 0xFFFF
        if self._dma_size is None or ndtr > self._dma_size:
            self._dma_size = ndtr                  # the size the stream was started with
        if ndtr == 0:
            return False                           # a finished normal-mode transfer
        size = self._dma_size
        m0 = regs.v.get(sb + 12, 0)
        write(m0 + (size - ndtr if cr & DMA_MINC else 0), b)
        ndtr -= 1
        if ndtr == 0 and cr & DMA_CIRC:
            ndtr = size
        regs.v[sb + 4] = ndtr
        return True

    def reset(self) -> None:
        """The USART's reset state (the line keeps what is in flight)."""
        self.regs = {BRR: 0, CR1: 0, CR2: 0, CR3: 0}
        self._dma_size = None
        self.rdr = 0
        self.rxne = self.ore = False
        self.tdr: int | None = None

    # --- the host's side ------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        """Bytes the host sends to the MCU (they arrive one per byte time)."""
        with self._lock:
            self._line_in.extend(data)

    def busy(self) -> bool:
        """Anything to move on the line (a byte in either direction)."""
        return bool(self._line_in) or self.tdr is not None

    def tick(self) -> None:
        """One byte time: the transmit register's byte goes out, the next byte comes in."""
        if not self.regs[CR1] & CR1_UE:
            return
        if self.tdr is not None:
            b = bytes([self.tdr])
            self.tdr = None
            self.sent += b
            if self.on_tx is not None:
                self.on_tx(b)
        with self._lock:
            b_in = self._line_in.popleft() if self._line_in else None
        if b_in is not None:
            if self._dma_take(b_in):
                return
            if self.rxne:
                self.ore = True                   # the byte in DR was not read in time: this one is lost
                self.overruns += 1
            else:
                self.rdr, self.rxne = b_in, True

    def irq_pending(self) -> bool:
        cr1 = self.regs[CR1]
        return bool((cr1 & CR1_RXNEIE and (self.rxne or self.ore)) or (cr1 & CR1_TXEIE and self.tdr is None))

    # --- the registers --------------------------------------------------------------------
    def covers(self, word: int) -> bool:
        return self.base <= word < self.base + self.SIZE

    def get(self, word: int) -> int:
        off = word - self.base
        if off == SR:
            return ((SR_TXE | SR_TC) if self.tdr is None else 0) | (SR_RXNE if self.rxne else 0) | \
                (SR_ORE if self.ore else 0)
        if off == DR:
            self.rxne = self.ore = False
            return self.rdr
        return self.regs.get(off, 0)

    def put(self, word: int, value: int) -> None:
        off = word - self.base
        if off == DR:
            if self.tdr is None and self.regs[CR1] & CR1_UE:
                self.tdr = value & 0xFF
            return
        if off == SR:
            return                                # rc_w0 bits the model does not keep
        self.regs[off] = value & 0xFFFF_FFFF
