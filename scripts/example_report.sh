#!/usr/bin/env bash
# Regenerates results/example/: what the tool produces, for a visitor who does not run it.
#   results/example/default/  `detumble report` of the built-in `default` study (report.html,
#                             self-contained; report.md with figures/)
#   results/example/paper/    `detumble paper`: comparison.md (the paper's claims against our
#                             numbers), figures.md (paper figure → file) and the figures as PNG
# The runs themselves go to results/default and results/paper (not committed).
# Usage: scripts/example_report.sh [path/to/detumble]   (default: cargo run --release)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ge 1 ]; then bin=("$1"); else cargo build --release --quiet; bin=(target/release/detumble); fi
rm -rf results/example results/paper results/default
"${bin[@]}" run default --out results/default
"${bin[@]}" report results/default --out results/example/default
"${bin[@]}" paper --out results/paper
mkdir -p results/example/paper
cp results/paper/comparison.md results/paper/figures.md results/example/paper/
for d in results/paper/*/; do
  name=$(basename "$d")
  mkdir -p "results/example/paper/$name"
  cp "$d"*.png "$d"figures.md "results/example/paper/$name/"
done
du -sh results/example
