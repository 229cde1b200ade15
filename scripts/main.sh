#!/usr/bin/env bash
# The main job on the embedded default: builds tandem and runs the whole
# realtime pipeline against the simulated Exo-H3, student and teacher
# (`tandem run --sim`) until Ctrl-C, or for --duration S.
# Extra arguments go to `tandem run`, e.g. ./scripts/main.sh --duration 30
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo build --release --locked --workspace --bins
exec ./target/release/tandem run --sim "$@"
