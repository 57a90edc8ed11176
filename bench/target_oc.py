#!/usr/bin/env python3
"""How often a realization test of the accuracy target passes: its operating characteristic.

The target reads: ratio of mean ATE (variant / central) <= 1.05 on every sequence. Measured over
N noise realizations per sequence, that ratio has a spread of its own, so even a variant exactly
as accurate as central fails the test some of the time. This resamples the paired (central,
variant) ATEs of a results CSV (sequence, noise_seed, central, <variant>...) with replacement, N
pairs per sequence, and prints the share of resamples in which every sequence reads <= the bound
(--baseline names another column to take the place of central):
- "as measured": the pairs as they are;
- "true ratio t": the variant's ATEs scaled per sequence so that the pool's ratio of means is
  exactly t, its spread and its pairing with central kept.
A resample is a seeded draw, so the figures repeat. Standard library only.

Usage: bench/target_oc.py [--csv bench/results/mid70-fresh-realizations-60s.csv]
                          [--variants profile,lz3] [--n 160,640] [--true 1.0,0.97,0.95]
                          [--baseline central] [--bound 1.05] [--resamples 4000] [--seed 1]
"""
import argparse
import csv
import random
import sys


def load_pairs(path, baseline, variant):
    """{sequence: [(baseline, variant)]} over the rows where both are filled."""
    pairs = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        for column in ("sequence", baseline, variant):
            if column not in (reader.fieldnames or []):
                sys.exit(f"target_oc: {path} has no column '{column}'")
        for row in reader:
            if row[baseline] and row[variant]:
                pairs.setdefault(row["sequence"], []).append(
                    (float(row[baseline]), float(row[variant])))
    if not pairs:
        sys.exit(f"target_oc: {path} has no row with both '{baseline}' and '{variant}'")
    return pairs


def ratio_of_means(pairs):
    return sum(v for _, v in pairs) / sum(c for c, _ in pairs)


def pass_rates(pairs, n, scale, bound, resamples, rng):
    """Share of resamples passing on every sequence, and on each sequence alone."""
    every = 0
    each = dict.fromkeys(pairs, 0)
    for _ in range(resamples):
        passed = True
        for sequence, pool in pairs.items():
            draw = [pool[rng.randrange(len(pool))] for _ in range(n)]
            if scale[sequence] * ratio_of_means(draw) <= bound:
                each[sequence] += 1
            else:
                passed = False
        every += passed
    return every / resamples, {s: k / resamples for s, k in each.items()}


def number_list(kind):
    """An argparse type: a comma-separated list of numbers of this kind."""
    def parse(text):
        try:
            return [kind(k) for k in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not a comma-separated list of {kind.__name__}: '{text}'")
    return parse


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--csv", default="bench/results/mid70-fresh-realizations-60s.csv")
    parser.add_argument("--variants", default="profile")
    parser.add_argument("--n", type=number_list(int), default="160,640",
                        help="realizations per sequence")
    parser.add_argument("--true", type=number_list(float), default="1.0,0.97,0.95",
                        help="true ratios to scale to")
    parser.add_argument("--baseline", default="central", help="the column the ratio is to")
    parser.add_argument("--bound", type=float, default=1.05)
    parser.add_argument("--resamples", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    targets = [None] + args.true  # None: as measured

    print("| variant | pool per sequence | ratio of means, pool | scaled to | N | "
          "P(every sequence <= %.2f) | P per sequence |" % args.bound)
    print("|---|---|---|---:|---:|---:|---|")
    for variant in args.variants.split(","):
        pairs = load_pairs(args.csv, args.baseline, variant)
        measured = {s: ratio_of_means(p) for s, p in pairs.items()}
        sizes = " ".join(f"{s} {len(p)}" for s, p in pairs.items())
        ratios = " ".join(f"{s} {r:.3f}" for s, r in measured.items())
        for target in targets:
            scale = {s: 1.0 if target is None else target / r for s, r in measured.items()}
            for n in args.n:
                rng = random.Random(args.seed)
                every, each = pass_rates(pairs, n, scale, args.bound, args.resamples, rng)
                per = " ".join(f"{s} {p:.2f}" for s, p in each.items())
                label = "as measured" if target is None else f"{target:.2f}"
                print(f"| {variant} | {sizes} | {ratios} | {label} | {n} | {every:.3f} | {per} |")


if __name__ == "__main__":
    main()
