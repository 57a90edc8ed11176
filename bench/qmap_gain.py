#!/usr/bin/env python3
"""Effective gain of the host's single-pass QMAP update for 2-bit residual codes.

In a direction the measurements dominate, the single-pass update (host/quantized_update.cpp) is
the weighted mean of the equivalent measurements y'_i with weights 1 / R'_i. If every residual
is r = mu + w (mu: the prior's true offset along the normal, w: noise), the update's expectation
divided by mu is its effective gain: 1 is unbiased, above 1 over-corrects. This prints that gain
for the l_z = 2 cells (-gate, -t), (-t, 0), (0, t), (t, gate) under a Gaussian-mixture noise,
for the moment match under a scaled predictive (c P, c sigma^2) with R' / c, c = 1 being the
paper's, and for the crude calibration of bench/README.md. Standard library only.

Usage: bench/qmap_gain.py [--sqrt-s-cm 4.43] [--sqrt-hph-cm 3.11] [--t-cm 2] [--gate-cm 30]
                          [--mixture 0.5:0.7,0.5:2.7] [--c 0.15,0.3,1,2]
"""
import argparse
import math


def cdf(x):
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def pdf(x):
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def truncated_moments(var, lo, hi):
    """Mean and variance of N(0, var) truncated to [lo, hi] (finite bounds)."""
    s = math.sqrt(var)
    a, b = lo / s, hi / s
    z = cdf(b) - cdf(a)
    m = (pdf(a) - pdf(b)) / z
    return s * m, var * (1.0 + (a * pdf(a) - b * pdf(b)) / z - m * m)


def qmap_equivalent(cell, s_var, hph, c):
    """eq_QMAP's (y', R') for one cell under the predictive scaled by c, R' back in the model."""
    s_c = c * s_var
    mean, var = truncated_moments(s_c, *cell)
    gap = s_c - var
    return s_c * mean / gap, (s_c * s_c / gap - c * hph) / c


def crude_equivalent(cell, spread_var, sigma2):
    mean, var = truncated_moments(spread_var, *cell)
    return mean, sigma2 + var


def cell_probability(mu, cell, mixture):
    return sum(w * (cdf((cell[1] - mu) / s) - cdf((cell[0] - mu) / s)) for w, s in mixture)


def expected_update(mu, cells, equivalents, mixture):
    p = [cell_probability(mu, cell, mixture) for cell in cells]
    num = sum(pi * y / r for pi, (y, r) in zip(p, equivalents))
    den = sum(pi / r for pi, (_, r) in zip(p, equivalents))
    return num / den


def gains(cells, equivalents, mixture):
    h = 1e-5
    slope = (expected_update(h, cells, equivalents, mixture) -
             expected_update(-h, cells, equivalents, mixture)) / (2 * h)
    return [slope] + [expected_update(mu, cells, equivalents, mixture) / mu
                      for mu in (0.01, 0.02, 0.04)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sqrt-s-cm", type=float, default=4.43, help="host's sqrt(S) (day02 p50)")
    ap.add_argument("--sqrt-hph-cm", type=float, default=3.11, help="host's sqrt(H P H^T)")
    ap.add_argument("--t-cm", type=float, default=2.0, help="inner threshold r_thr / 2")
    ap.add_argument("--gate-cm", type=float, default=30.0, help="residual gate r_gate")
    ap.add_argument("--mixture", default="0.5:0.7,0.5:2.7",
                    help="noise as weight:sigma_cm,... (fits the per-scan spread measured)")
    ap.add_argument("--crude-sigma-cm", type=float, default=1.67)
    ap.add_argument("--c", default="0.15,0.3,1,2", help="predictive scales")
    args = ap.parse_args()
    cm = 0.01
    s_var, hph = (args.sqrt_s_cm * cm) ** 2, (args.sqrt_hph_cm * cm) ** 2
    t, gate = args.t_cm * cm, args.gate_cm * cm
    cells = [(-gate, -t), (-t, 0.0), (0.0, t), (t, gate)]
    mixture = [(float(w), float(s) * cm) for w, s in
               (part.split(":") for part in args.mixture.split(","))]
    rows = [(f"c = {c}", [qmap_equivalent(cell, s_var, hph, float(c)) for cell in cells])
            for c in args.c.split(",")]
    rows.append(("crude", [crude_equivalent(cell, (args.crude_sigma_cm * cm) ** 2,
                                            s_var - hph) for cell in cells]))
    print("| update | y' end / inner cm | gain mu->0 | mu = 1 cm | 2 cm | 4 cm |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, eq in rows:
        g = gains(cells, eq, mixture)
        print(f"| {name} | {eq[3][0] / cm:.2f} / {eq[2][0] / cm:.2f} | "
              + " | ".join(f"{x:.2f}" for x in g) + " |")


if __name__ == "__main__":
    main()
