"""The firmware image in closed loop with its operator link open: ``pll-codegen emulate``.

:class:`Emulation` runs the image at the ISR level (:class:`host_sim.pil.PilStep` with
``link=True``: the reset vector, the main loop, the control and USART interrupts)
against the plant of a scenario, in a thread of its own, and connects the emulated
USART to a host: :class:`EmulatedPort` (an in-process port with pyserial's ``write``
and ``read``, for :class:`pll_codegen.link.Link` in scripts and tests) or a
pseudo-terminal (:class:`PtyBridge`: ``/dev/pts/N``, which ``pll-codegen console`` and
any serial program open as a board's).

In the emulation the operator sets the power over the link, as on the bench: the
scenario gives the grid and its events, and its ``p_ref`` events are not applied (the
firmware starts with the set point it was built with, ``reference.p_ref_w``). The
enable pin is open (released to its pull: disabled, and the ``enabled`` column 0) unless
``pin_enable``; then it follows the scenario's ``enable_t`` and its enable events, ORed
with the link's enable.

Time is emulated: the firmware sees 30 kHz periods however fast the host runs them; a
host on the pseudo-terminal sees the emulated firmware answer slower than a board.
"""
from __future__ import annotations

import dataclasses
import os
import queue
import threading
import time

from pll_codegen.config import Config
from pll_codegen.scenario import Scenario

__all__ = ["Emulation", "EmulatedPort", "PtyBridge"]

class EmulatedPort:
    """An in-process serial port on the emulated USART: ``write`` queues bytes on the
    line to the MCU, ``read(n)`` returns what the MCU sent, waiting up to ``timeout``
    [s] of wall time for the first byte (pyserial's semantics)."""

    def __init__(self, uart, timeout: float = 0.05):
        self.uart = uart
        self.timeout = timeout
        self._rx: queue.Queue[bytes] = queue.Queue()
        self._buf = bytearray()
        uart.on_tx = self._rx.put

    def write(self, data: bytes) -> int:
        self.uart.feed(bytes(data))
        return len(data)

    def read(self, n: int = 1) -> bytes:
        if not self._buf:
            try:
                self._buf += self._rx.get(timeout=self.timeout)
            except queue.Empty:
                return b""
        while True:
            try:
                self._buf += self._rx.get_nowait()
            except queue.Empty:
                break
        out, self._buf = bytes(self._buf[:n]), self._buf[n:]
        return out

    def close(self) -> None:
        pass


class PtyBridge:
    """A pseudo-terminal on the emulated USART: :attr:`name` (``/dev/pts/N``) is the
    board's serial port. :meth:`poll` (once per control period, from the emulation)
    moves what the host wrote onto the line; what the MCU sends goes to the host as it
    leaves the USART."""

    def __init__(self, uart):
        import tty
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)                 # bytes as they are: no echo, no line discipline
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        self.uart = uart
        uart.on_tx = self._to_host

    def _to_host(self, b: bytes) -> None:
        try:
            os.write(self.master, b)
        except OSError:                        # nobody listening, or the host's buffer full: lost
            pass

    def poll(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return
        if data:
            self.uart.feed(data)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class _LinkAdapter:
    """The integer adapter of the PIL, with the set point left to the link."""

    def __init__(self, inner):
        self.inner = inner
        self.arr = inner.arr
        self.impl = inner.impl

    def set_power(self, p_w: float) -> None:
        pass                                   # the operator sets the power over the link

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc_v=None):
        return self.inner.step(i_abc, ig_abc, v_abc, flags, vdc_v)

    def mcu_reset(self, recorded_fault: int = 0) -> None:
        self.inner.mcu_reset(recorded_fault)

    def decode(self, outs):
        return self.inner.decode(outs)

    def __getattr__(self, name):
        return getattr(self.inner, name)


class Emulation:
    """The firmware of ``cfg`` in closed loop on ``scenario`` with its link open.

    ``pty``: expose the USART on a pseudo-terminal (:attr:`pty_name`); else
    :attr:`port` is an :class:`EmulatedPort`. :meth:`start` runs the scenario in a
    thread; :attr:`k` is the control period reached, :attr:`result` the
    :class:`host_sim.closed_loop.RunResult` once it has ended (:attr:`error`: what
    stopped it otherwise). ``realtime``: never run ahead of the wall clock (for a
    person at the console; the emulation is usually slower than real time anyway).
    """

    def __init__(self, cfg: Config, scenario: Scenario, *, pty: bool = False, pin_enable: bool = False,
                 realtime: bool = False, count: bool = False):
        from host_sim.adapters import IntegerAdapter
        from host_sim.pil import PilStep
        if not pin_enable:                     # the pin open all along: the scenario never enables
            scenario = dataclasses.replace(scenario, enable_t=scenario.duration,
                                           events=tuple(e for e in scenario.events
                                                        if e.kind not in ("enable", "disable")))
        self.cfg, self.scenario = cfg, scenario
        self.pil = PilStep(cfg, "isr", link=True, count=count, measure_stack=False)
        self.adapter = _LinkAdapter(IntegerAdapter(cfg, cfg.reference.p_ref_w, self.pil))
        self.pty = PtyBridge(self.pil.uart) if pty else None
        self.port = None if pty else EmulatedPort(self.pil.uart)
        self.realtime = realtime
        self.k = -1
        self.result = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def pty_name(self) -> str | None:
        return self.pty.name if self.pty is not None else None

    @property
    def t(self) -> float:
        """The emulated time reached [s]."""
        return max(0, self.k) * self.cfg.ts_s

    def _on_step(self, k: int, ctrl) -> None:
        self.k = k
        if self.pty is not None:
            self.pty.poll()
        if self._stop.is_set():
            raise _Stopped()
        if self.realtime and k % 300 == 0:
            ahead = k * self.cfg.ts_s - (time.monotonic() - self._t0)
            if ahead > 0:
                time.sleep(ahead)

    def _run(self) -> None:
        from host_sim.closed_loop import run_closed_loop
        self._t0 = time.monotonic()
        try:
            self.result = run_closed_loop(self.cfg, self.scenario, self.adapter, controller="pil-isr",
                                          on_step=self._on_step)
        except _Stopped:
            pass
        except BaseException as e:  # noqa: BLE001 - reported to the caller, never lost
            self.error = e

    def start(self) -> "Emulation":
        self._thread = threading.Thread(target=self._run, name="pll-codegen emulate", daemon=True)
        self._thread.start()
        return self

    def wait_until(self, t_s: float, timeout: float = 600.0) -> None:
        """Block until the emulation has reached ``t_s`` [s] of emulated time (or ended)."""
        deadline = time.monotonic() + timeout
        while self.t < t_s and self.running():
            if time.monotonic() > deadline:
                raise TimeoutError(f"the emulation reached {self.t:.4f} s, not {t_s} s, in {timeout} s")
            time.sleep(0.005)

    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout: float | None = None):
        """Wait for the end of the scenario; the run's result (re-raises what stopped it)."""
        if self._thread is not None:
            self._thread.join(timeout)
        if self.error is not None:
            raise self.error
        return self.result

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.pty is not None:
            self.pty.close()


class _Stopped(Exception):
    pass
