#!/usr/bin/env bash
# The main job on the simulated rig: build the demo stimuli, run protocols/demo.toml
# (12 trials) through the lens emulator, headless presenter and simulated
# autorefractor, extract pupil and refraction from every recorded frame, and export
# per-trial traces, summaries and plots.
# ACCOM=/path/to/accom (e.g. ACCOM=accom for an installed one) uses that binary instead
# of building this checkout.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -n "${ACCOM:-}" ]]; then
    accom=$ACCOM
    command -v "$accom" >/dev/null || { echo "ACCOM=$accom is not a command" >&2; exit 2; }
else
    cargo build --release --quiet
    accom=./target/release/accom
fi
"$accom" stimuli build stimuli/demo.toml
session=$("$accom" run protocols/demo.toml --sim --subject demo)
"$accom" extract "$session"
"$accom" export "$session" >/dev/null
echo
echo "session:      $session"
echo "journal:      $session/events.jsonl"
echo "per frame:    $session/derived/frames.csv"
echo "traces:       $session/derived/traces.csv, trials.csv, summary.csv, median_traces.csv"
echo "statistics:   $session/derived/statistics.md, anova.csv, pairwise.csv"
echo "plots:        $session/derived/plots/"
echo "ground truth: $(dirname "$(dirname "$session")")/.sim-truth/$(basename "$(dirname "$session")")/$(basename "$session").csv (the simulated subject; not part of the session)"
