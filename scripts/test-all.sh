#!/usr/bin/env bash
# Runs every check of tandem: formatting, lints, all tests (unit, property,
# end-to-end), and builds the benchmarks. Installs what it needs first.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
# The Python packages were installed by setup: a missing one is a failure, not a skip.
export TANDEM_REQUIRE_PY_MCAP=1
# ROS 1 (roscore, rospy) and Cyclone DDS were installed by setup too: the
# teacher-from-the-network tests run on the real transports, never skip.
export TANDEM_REQUIRE_ROS1=1 TANDEM_REQUIRE_ROS2=1

echo "== cargo fmt"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== cargo test"
cargo build --workspace --bins --locked
cargo test --workspace --locked
echo "== kernel CAN test (qemu VM, real SocketCAN)"
./scripts/vm-can-test.sh
echo "== kernel CAN test on the PREEMPT_RT kernel"
TANDEM_VM_KERNEL=rt TANDEM_VM_NO_BUILD=1 ./scripts/vm-can-test.sh
echo "== benchmarks build"
cargo bench --workspace --locked --no-run
./scripts/fuzz.sh # the CAN codec, FUZZ_SECONDS (default 60) over fuzz/corpus; fails on a crash
echo "== all checks passed"
