"""``pll-codegen console``: the operator link from a terminal, one command or a session.

Each command goes through :class:`pll_codegen.link.Link`: the answers are printed with
their units; a refusal prints the target's reason and the command fails (exit 1), as
does a target that does not answer. ``stream`` writes the samples to a CSV file and a
PNG plot beside it.
"""
from __future__ import annotations

import cmd
import csv
import shlex
from pathlib import Path

from .config import ConfigError
from .link import Link, LinkError

__all__ = ["COMMANDS", "run_command", "Console", "write_stream", "plot_stream", "format_reply"]

#: the console's commands: name -> (arguments, what it does)
COMMANDS = {
    "info": ("", "the firmware's version, protocol, configuration digest, build and control frequency"),
    "status": ("", "state, faults, reset cause, estimates, currents and references, DC link, counters"),
    "enable": ("", "the operator enable (refused in FAULT: ack first)"),
    "disable": ("", "disable: RUN ramps the current down (STOP), then READY"),
    "set-power": ("W [--q VAR] [--ramp W/S]", "new P and Q set points (a step unless --ramp)"),
    "ack": ("", "fault acknowledge: FAULT -> READY when no fault is present"),
    "impedance": ("", "the grid impedance in use (rg, Lg) and its identification's outcome ([zg])"),
    "stream": ("--seconds S --out FILE.csv [--decimation N]", "telemetry to FILE.csv and FILE.png"),
}

#: units of the replies' fields, for printing
_UNITS = {"f_hat": "Hz", "vg_hat": "V", "e_phi": "deg", "id": "A", "iq": "A", "id_ref": "A", "iq_ref": "A",
          "vdc": "V", "rg_hat": "ohm", "lg_hat": "H", "p_ref_w": "W", "q_ref_var": "var", "f_pwm_hz": "Hz"}
#: the stream's CSV columns: (column, sample key, unit)
STREAM_COLUMNS = (("t_s", "t_s"), ("index", "index"), ("lost", "lost"), ("state", "state"), ("fault", "fault"),
                  ("f_hat_hz", "f_hat"), ("vg_hat_v", "vg_hat"), ("e_phi_deg", "e_phi"), ("id_a", "id"),
                  ("iq_a", "iq"), ("id_ref_a", "id_ref"), ("iq_ref_a", "iq_ref"), ("vdc_v", "vdc"))


def format_reply(d: dict) -> str:
    """A reply as aligned ``name  value unit`` lines."""
    w = max(len(k) for k in d)
    lines = []
    for k, v in d.items():
        if isinstance(v, float):
            v = f"{v:.4f}"
        elif isinstance(v, list):
            v = ", ".join(v) if v else "none"
        elif k in ("config_digest", "build", "reset_cause"):
            v = f"0x{v:08x}"
        elif k == "fw_version":
            v = f"{v >> 16}.{v >> 8 & 0xFF}.{v & 0xFF}"
        lines.append(f"{k:<{w}}  {v}" + (f" {_UNITS[k]}" if k in _UNITS else ""))
    return "\n".join(lines)


def write_stream(rows: list[dict], path: Path) -> None:
    """The stream's samples as CSV (:data:`STREAM_COLUMNS`; ``fault``: names joined by ``|``)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([c for c, _ in STREAM_COLUMNS])
        for r in rows:
            w.writerow(["|".join(r[k]) if k == "fault" else (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k])
                        for _, k in STREAM_COLUMNS])


def plot_stream(rows: list[dict], path: Path, title: str = "operator link stream") -> None:
    """Frequency, amplitude and phase-error estimates, the dq currents against their
    references and the DC link over the streamed time, as the simulation plots them."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = [r["t_s"] for r in rows]
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    ax[0].plot(t, [r["f_hat"] for r in rows], label="f_hat")
    ax[0].set_ylabel("Hz")
    ax[1].plot(t, [r["vg_hat"] for r in rows], label="Vg_hat")
    ax[1].set_ylabel("V")
    a2 = ax[1].twinx()
    a2.plot(t, [r["e_phi"] for r in rows], color="C3", lw=0.8, label="phase error")
    a2.set_ylabel("deg")
    for key, ref, c in (("id", "id_ref", "C0"), ("iq", "iq_ref", "C1")):
        ax[2].plot(t, [r[key] for r in rows], color=c, label=key)
        ax[2].plot(t, [r[ref] for r in rows], color=c, ls="--", label=ref)
    ax[2].set_ylabel("A")
    ax[3].plot(t, [r["vdc"] for r in rows], label="Vdc")
    ax[3].set_ylabel("V")
    ax[3].set_xlabel("target time [s]")
    lost = sum(r["lost"] for r in rows)
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{title}: {len(rows)} samples, {lost} lost")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _set_power_args(words: list[str]) -> tuple[float, float, float]:
    import argparse
    p = argparse.ArgumentParser(prog="set-power", add_help=False, exit_on_error=False)
    p.add_argument("p_w", type=float)
    p.add_argument("--q", type=float, default=0.0)
    p.add_argument("--ramp", type=float, default=0.0)
    try:
        a = p.parse_args(words)
    except (argparse.ArgumentError, SystemExit) as e:
        raise ConfigError("set-power", " ".join(words), f"usage: set-power W [--q VAR] [--ramp W/S] ({e})") from None
    return a.p_w, a.q, a.ramp


def _stream_args(words: list[str]) -> tuple[float, Path, int]:
    import argparse
    p = argparse.ArgumentParser(prog="stream", add_help=False, exit_on_error=False)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--decimation", type=int, default=30)
    try:
        a = p.parse_args(words)
    except (argparse.ArgumentError, SystemExit) as e:
        raise ConfigError("stream", " ".join(words), "usage: stream --seconds S --out FILE.csv [--decimation N] "
                          f"({e})") from None
    if not a.seconds > 0:
        raise ConfigError("stream --seconds", a.seconds, "must be > 0")
    if not 1 <= a.decimation <= 0xFFFF:
        raise ConfigError("stream --decimation", a.decimation, "must be 1..65535 control periods")
    return a.seconds, Path(a.out), a.decimation


def run_command(link: Link, words: list[str], out=print) -> None:
    """Run one console command (``words``: its name and arguments) on ``link``.

    Raises
    ------
    ConfigError
        An unknown command or bad arguments.
    pll_codegen.link.Refused, pll_codegen.link.LinkError
        The target refused it, or did not answer.
    """
    if not words:
        return
    name, rest = words[0], words[1:]
    if name not in COMMANDS:
        raise ConfigError("command", name, "must be one of " + ", ".join(COMMANDS))
    if name in ("info", "status", "enable", "disable", "ack", "impedance") and rest:
        raise ConfigError(name, " ".join(rest), f"{name} takes no arguments")
    if name == "info":
        out(format_reply(link.info()))
    elif name == "status":
        out(format_reply(link.status()))
    elif name == "impedance":
        out(format_reply(link.impedance()))
    elif name == "enable":
        link.enable()
        out("enable: accepted")
    elif name == "disable":
        link.disable()
        out("disable: accepted")
    elif name == "ack":
        link.ack()
        out("ack: accepted")
    elif name == "set-power":
        p, q, ramp = _set_power_args(rest)
        link.set_power(p, q, ramp)
        out(f"set-power: accepted, P = {p:g} W, Q = {q:g} var" + (f", ramp {ramp:g} W/s" if ramp else ", a step"))
    elif name == "stream":
        seconds, path, dec = _stream_args(rest)
        if path.suffix.lower() != ".csv":
            raise ConfigError("stream --out", str(path), "must name a .csv file (the plot goes beside it, .png)")
        if not path.parent.is_dir():
            raise ConfigError("stream --out", str(path), f"{path.parent} is not a folder")
        rows = link.stream(seconds, dec)
        write_stream(rows, path)
        png = path.with_suffix(".png")
        plot_stream(rows, png)
        lost = sum(r["lost"] for r in rows)
        out(f"stream: {len(rows)} samples over {seconds:g} s ({lost} lost); wrote {path}, {png}")


class Console(cmd.Cmd):
    """The interactive session: every command of :data:`COMMANDS`, ``help`` and ``quit``."""

    intro = "pll-codegen console: " + ", ".join(COMMANDS) + "; help, quit"
    prompt = "pllc> "

    def __init__(self, link: Link, stdout=None):
        super().__init__(stdout=stdout)
        self.link = link
        self.failures = 0

    def _say(self, text: str) -> None:
        self.stdout.write(text + "\n")

    def default(self, line: str) -> bool:
        try:
            run_command(self.link, shlex.split(line), self._say)
        except (ConfigError, LinkError, ValueError) as e:
            self.failures += 1
            self._say(f"error: {e}")
        return False

    def do_help(self, arg: str) -> None:
        for name, (args, doc) in COMMANDS.items():
            self._say(f"  {name} {args}".rstrip().ljust(52) + doc)
        self._say("  quit".ljust(52) + "leave the session")

    def do_quit(self, arg: str) -> bool:
        return True

    do_exit = do_quit
    do_EOF = do_quit

    def emptyline(self) -> bool:
        return False
