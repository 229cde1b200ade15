#!/usr/bin/env bash
# The main job on the embedded default: builds tandem and draws the paper's
# impedance profiles (Fig. 3) from the discrete filter tandem runs.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
out=${1:-out}
mkdir -p "$out"
cargo build --release --locked -p tandem
./target/release/tandem bode --csv "$out/bode.csv" --png "$out/fig3_bode.png"
echo "wrote $out/bode.csv and $out/fig3_bode.png"
