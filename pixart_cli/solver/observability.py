"""Eigen-analysis of the reduced information matrix: which parameter combinations the data cannot
determine (docs/solver.md).

The reduced information ``S`` (board poses marginalised) is normalised to correlation scale,
``Sn = D^-1/2 S D^-1/2`` with ``D = diag(S)``, so the eigenvalues do not depend on units. A direction
``v`` (unit, normalised space) with ``eig / eig_max < null_ratio`` is *unobservable*; below
``poor_ratio`` it is *poorly determined*. Parameters with zero information (``S_ii = 0``, e.g. EUCM's
beta at alpha = 0) are reported alone with eigenvalue 0.

For two parameters with correlation rho the normalised eigenvalues are ``1 +- rho``, so a ratio of
1e-5 corresponds to a correlation of about 1 - 2e-5 (relative to a largest eigenvalue near 2).
``1/eig`` is the factor by which the variance along the direction exceeds its value with everything
else known: on the lab's narrow (~45 deg) cameras principal point and camera rotation trade at
ratios ~1e-7 in healthy data, so the global thresholds sit below that (1e-10 unobservable, 1e-8
poor). Entanglements *within* one camera's intrinsics (EUCM alpha vs beta, distortion terms) are
found separately on each camera's conditional block ``S_cc`` (poses and other cameras known),
normalised the same way: ratio below ``intrinsic_ratio`` (1e-4; alpha-beta at 45 deg gives ~5e-6,
the next direction ~1e-2) gives level "entangled".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pixart_cli.solver.problem import WeakDirection

log = logging.getLogger(__name__)

MIN_COMPONENT = 0.05   # components of a direction smaller than this are not listed


@dataclass
class Analysis:
    """Result of :func:`analyse`: ``scale`` (F,) = sqrt(diag S) (0 where no information);
    eigenvalues ``w`` (ascending) and vectors ``V`` of the normalised matrix over ``informed``
    parameters; ``weak`` the reported directions."""

    scale: np.ndarray
    informed: np.ndarray
    w: np.ndarray
    V: np.ndarray
    weak: list[WeakDirection]


def analyse(S: np.ndarray, names: list[str], null_ratio: float, poor_ratio: float) -> Analysis:
    """Weak directions of the (F,F) information matrix ``S``; see the module docstring."""
    F = len(S)
    d = np.diag(S).copy()
    dmax = float(np.max(d)) if F else 0.0
    informed = d > max(dmax, 1e-300) * 1e-30
    scale = np.where(informed, np.sqrt(np.where(informed, d, 1.0)), 0.0)
    weak: list[WeakDirection] = []
    for i in np.flatnonzero(~informed):
        weak.append(WeakDirection(0.0, 0.0, [(names[i], 1.0)], "unobservable"))
    idx = np.flatnonzero(informed)
    if len(idx):
        s = scale[idx]
        Sn = S[np.ix_(idx, idx)] / np.outer(s, s)
        Sn = 0.5 * (Sn + Sn.T)
        w, V = np.linalg.eigh(Sn)
    else:
        w, V = np.zeros(0), np.zeros((0, 0))
    wmax = float(w[-1]) if len(w) else 0.0
    for k in range(len(w)):
        ratio = float(w[k]) / wmax if wmax > 0 else 0.0
        if ratio >= poor_ratio:
            break
        v = V[:, k]
        j = int(np.argmax(np.abs(v)))
        if v[j] < 0:
            v = -v
        order = np.argsort(-np.abs(v))
        comps = [(names[idx[i]], float(v[i])) for i in order if abs(v[i]) >= MIN_COMPONENT]
        level = "unobservable" if ratio < null_ratio else "poor"
        weak.append(WeakDirection(max(float(w[k]), 0.0), max(ratio, 0.0), comps, level))
    for wd in weak:
        log.info("%s direction (ratio %.2g): %s", wd.level, wd.ratio,
                 ", ".join(f"{n} {c:+.2f}" for n, c in wd.components[:6]))
    return Analysis(scale, informed, w, V, weak)


def intrinsic_entanglements(S: np.ndarray, names: list[str], groups: list[np.ndarray],
                            ratio: float) -> list[WeakDirection]:
    """Directions within each group of parameters (one camera's free intrinsics: indices into S)
    whose normalised conditional eigenvalue ratio is below ``ratio`` (level "entangled")."""
    out: list[WeakDirection] = []
    for g in groups:
        if len(g) < 2:
            continue
        B = S[np.ix_(g, g)]
        d = np.diag(B)
        ok = d > 0
        g2 = g[ok]
        if len(g2) < 2:
            continue
        s = np.sqrt(d[ok])
        Bn = B[np.ix_(ok, ok)] / np.outer(s, s)
        w, V = np.linalg.eigh(0.5 * (Bn + Bn.T))
        if w[-1] <= 0:
            continue
        for k in range(len(w)):
            r = float(w[k]) / float(w[-1])
            if r >= ratio:
                break
            v = V[:, k]
            if v[int(np.argmax(np.abs(v)))] < 0:
                v = -v
            order = np.argsort(-np.abs(v))
            comps = [(names[g2[i]], float(v[i])) for i in order if abs(v[i]) >= MIN_COMPONENT]
            out.append(WeakDirection(max(float(w[k]), 0.0), max(r, 0.0), comps, "entangled"))
            log.info("entangled intrinsics (ratio %.2g): %s", r,
                     ", ".join(f"{n} {c:+.2f}" for n, c in comps))
    return out
