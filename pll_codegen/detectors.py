"""The baselines' phase detectors: the industry's PLLs on the PCC voltage.

The three baselines (``pll.kind`` = ``srf``, ``ddsrf``, ``dsogi``) share the PLL of the
conventional kinds (PI, feed-forward, conditional integration) and an SRF detector
``e = -v_q / V_ref`` on the PCC voltage. They differ in what the detector sees:

``srf``
    the PCC voltage itself (the SRF-PLL; an unbalance ripples it at 2 w).
``ddsrf``
    the decoupled double synchronous frame (Rodriguez et al., IEEE TPEL 22(2), 2007):
    the voltage in the positive frame ``P = e^{-j theta} x`` and in the negative one
    ``N = e^{+j theta} x`` (complex ``x = v_alpha + j v_beta``); each frame's copy of the
    other sequence is removed with the other frame's low-passed decoupled value,
    ``P* = P - e^{-j 2 theta} LPF(N*)``, ``N* = N - e^{+j 2 theta} LPF(P*)``, with a
    first-order low-pass at ``w0 / sqrt(2)`` (the paper's choice for a critically damped
    decoupling). The detector sees ``P*``.
``dsogi``
    the dual second-order generalised integrator (Rodriguez et al., PESC 2006): one SOGI
    per axis with gain ``k = sqrt(2)``, tuned to the PLL's own frequency ``w' = u1``, gives
    the in-phase ``d`` and quadrature ``q`` parts of each axis; the positive sequence is
    ``(d + j q) / 2``. Discretised per period as ``d' = d + k w' Ts (x - d) - w' Ts q``,
    ``q' = q + w' Ts d'``; the quadrature output is the mean ``(q + q') / 2`` (exactly a
    quarter period behind ``d'`` at ``w'``, so the negative sequence is nulled to 5e-6),
    and ``d'`` leads the sample by one period, which the constant ``g = e^{-j w0 Ts} / 2``
    takes back.

:func:`detector_constants` holds the numbers; the float model (:mod:`pll_codegen.model`),
the integer step and the stability check (:mod:`pll_codegen.stability`) use them.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .config import BASELINE_KINDS, Config

__all__ = ["SOGI_K", "DDSRF_WF", "DetectorConstants", "detector_constants", "detector_of"]

#: the SOGI's damping gain (sqrt 2: the usual compromise of speed and selectivity)
SOGI_K = math.sqrt(2.0)
#: the DDSRF's decoupling low-pass corner, per unit of the nominal w0
DDSRF_WF = 1.0 / math.sqrt(2.0)


class DetectorConstants(NamedTuple):
    """Per-period constants of the baselines' detectors."""
    kf: float           #: DDSRF: the low-pass's factor 1 - exp(-wf Ts)
    sogi_k: float       #: DSOGI: the SOGI's gain k
    g: complex          #: DSOGI: e^{-j w0 Ts} / 2, the positive sequence's scale and one-period lag


def detector_constants(cfg: Config) -> DetectorConstants:
    """The baselines' detector constants at ``cfg``'s nominal frequency and period."""
    w0, ts = cfg.omega_nom, cfg.ts_s
    return DetectorConstants(kf=1.0 - math.exp(-DDSRF_WF * w0 * ts), sogi_k=SOGI_K,
                             g=0.5 * complex(math.cos(w0 * ts), -math.sin(w0 * ts)))


def detector_of(kind: str) -> str:
    """The phase detector of a PLL kind: ``atan`` or ``srf`` (the baselines' is SRF)."""
    if kind in BASELINE_KINDS:
        return "srf"
    return kind.split("_", 1)[1]
