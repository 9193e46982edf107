#!/usr/bin/env bash
# Drives the simulated rig's lens end to end: starts the Lens Driver 4 emulator on a
# pseudo-terminal, then talks to it with `accom lens` exactly as to a real driver.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
accom=./target/release/accom
link=$(mktemp -u /tmp/accom-lens.XXXXXX)
"$accom" sim-lens --link "$link" >/dev/null &
emulator=$!
trap 'kill $emulator 2>/dev/null || true' EXIT
for _ in $(seq 100); do [ -e "$link" ] && break; sleep 0.05; done
set -x
"$accom" lens --port "$link" info
"$accom" lens --port "$link" --rig hardware/study-rig.toml set-power 1.5
"$accom" lens --port "$link" --rig hardware/study-rig.toml get
"$accom" lens --port "$link" --rig hardware/study-rig.toml set-power 2.9
"$accom" lens --port "$link" --rig hardware/study-rig.toml set-power 12 || true
"$accom" lens --port "$link" safe
