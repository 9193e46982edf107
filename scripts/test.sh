#!/usr/bin/env bash
# The tests: everything `cargo test --all-targets` runs, with live capture (`v4l2`) and
# the test oracles the hard-case bench uses (`oracles`) built in, after installing the
# Debian packages the build and the window tests need (scripts/system-packages.sh says
# which and why).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/system-packages.sh
cargo test --all-targets --locked --features v4l2,oracles "$@"
