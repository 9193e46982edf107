#!/usr/bin/env bash
# The hostile conditions of issue 36, each run against the release binary on the
# simulated rig, with a verdict per case: a clear refusal or a completed session, no
# recorded frame lost or hidden. About two minutes; prints a table and exits 1 if any
# case fails. Needs root for the read-only case (a read-only tmpfs) only when run as
# root; otherwise a copy without write permission stands in.
#
#   cargo build --release && scripts/hostile-conditions.sh
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
ACCOM=${ACCOM:-$ROOT/target/release/accom}
[ -x "$ACCOM" ] || { echo "no $ACCOM: cargo build --release first" >&2; exit 2; }
WORK=$(mktemp -d /tmp/accom-hostile.XXXXXX)
trap 'umount "$WORK/ro" 2>/dev/null; chmod -R u+w "$WORK" 2>/dev/null; rm -rf "$WORK"' EXIT
FAILED=0
RESULTS=()
verdict() { # case, ok (0/1), what happened
    local mark=pass
    if [ "$2" != 0 ]; then mark=FAIL; FAILED=1; fi
    RESULTS+=("| $1 | $mark | $3 |")
    printf '%-4s %s: %s\n' "$mark" "$1" "$3" >&2
}
kinds() { grep -o '"kind":"[a-z_]*"' "$1" | cut -d'"' -f4; }
last_kind() { tail -n 1 "$1" | grep -o '"kind":"[a-z_]*"' | cut -d'"' -f4; }

# A tiny lab: a 64×36 stimulus set and four 2.5-s trials.
cd "$WORK"
cp "$ROOT"/scripts/hostile-lab/{tiny,protocol}.toml .
sed -i "s|^rig = .*|rig = \"$ROOT/hardware/sim-rig.toml\"|" tiny.toml
"$ACCOM" -q stimuli build tiny.toml >/dev/null 2>&1 || { echo "stimuli build failed" >&2; exit 1; }
session_of() { ls -d "$1"/*/ | head -n 1 | sed 's|/$||'; }
# A complete session to damage copies of.
"$ACCOM" -q run protocol.toml --sim --subject base --out sessions >/dev/null 2>&1
BASE=$(session_of sessions/base)
"$ACCOM" -q extract "$BASE" >/dev/null 2>&1
FRAMES=$(ls "$BASE/frames" | grep -c '\.png$')
copy() { rm -rf "$WORK/$1"; cp -r "$BASE" "$WORK/$1"; echo "$WORK/$1"; }

# 1. 1,100 idle monitor clients under a 1,024 open-file limit (hard and soft): each
#    sends half a request, then a header every 5 s.
port_of() { grep -m1 -o 'monitor: http://[0-9.:]*' "$1" | sed 's|.*:||'; }
prlimit --nofile=1024:1024 "$ACCOM" run protocol.toml --sim --speed 1 --subject c1 \
    --out sessions --monitor 127.0.0.1:0 2>c1.err >/dev/null &
RUN=$!
for _ in $(seq 100); do PORT=$(port_of c1.err); [ -n "$PORT" ] && break; sleep 0.1; done
( ulimit -n 4096
  trap '' PIPE # the server closes clients beyond its cap: writes to them must not kill us
  fds=()
  for _ in $(seq 1100); do
      exec {fd}<>"/dev/tcp/127.0.0.1/$PORT" 2>/dev/null || continue
      printf 'GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n' >&"$fd" 2>/dev/null
      fds+=("$fd")
  done
  echo "${#fds[@]}" > c1.opened
  for round in $(seq 8); do
      sleep 5
      for fd in "${fds[@]}"; do printf 'X-Slow-%s: 1\r\n' "$round" >&"$fd" 2>/dev/null; done
  done ) &
CLIENTS=$!
START=$(date +%s)
wait "$RUN"; CODE=$?
WAITED=$(( $(date +%s) - START ))
kill "$CLIENTS" 2>/dev/null; wait "$CLIENTS" 2>/dev/null
S=$(session_of sessions/c1)
ENDS=$(kinds "$S/events.jsonl" | grep -c '^trial_end$')
[ "$CODE" = 0 ] && [ "$ENDS" = 4 ] && ! grep -q 'Too many open files' c1.err
verdict "1,100 idle monitor clients, 1,024-file limit" $? \
    "exit $CODE, $ENDS/4 trials, $(cat c1.opened) clients connected, process gone ${WAITED} s after the clients began"

# 2. A client holding half a request when the session ends.
"$ACCOM" run protocol.toml --sim --speed 1 --subject c2 --out sessions \
    --monitor 127.0.0.1:0 2>c2.err >/dev/null &
RUN=$!
for _ in $(seq 100); do PORT=$(port_of c2.err); [ -n "$PORT" ] && break; sleep 0.1; done
exec {HALF}<>"/dev/tcp/127.0.0.1/$PORT"
printf 'GET / HTTP/1.1\r\n' >&"$HALF"
wait "$RUN"; CODE=$?
ENDED=$(grep -c 'session complete' c2.err)
exec {HALF}>&-
[ "$CODE" = 0 ] && [ "$ENDED" = 1 ]
verdict "half a request held when the session ends" $? "exit $CODE once the session completed (the client was still connected)"

# 3–5. Journals no kill leaves: resume must refuse with the line, writing nothing.
refuses() { # case name, copy, expected text
    local before after out code
    before=$(sha256sum "$2/events.jsonl")
    out=$("$ACCOM" run --resume "$2" 2>&1); code=$?
    after=$(sha256sum "$2/events.jsonl")
    [ "$code" = 2 ] && grep -q "$3" <<<"$out" && [ "$before" = "$after" ]
    verdict "$1" $? "exit $code: $(grep -m1 -o "$3.\{0,60\}" <<<"$out")"
}
C=$(copy cut); LINES=$(wc -l < "$C/events.jsonl")
FIRST_END=$(grep -n '"kind":"trial_end"' "$C/events.jsonl" | head -n 1 | cut -d: -f1)
head -n $((FIRST_END - 1)) "$BASE/events.jsonl" > "$C/events.jsonl"
refuses "journal cut in half ($((FIRST_END - 1)) of $LINES lines)" "$C" "past the journal's last event"
IN_LAST=$(grep -n '"kind":"trial_end"' "$BASE/events.jsonl" | tail -n 2 | head -n 1 | cut -d: -f1)
for t in 18446744073709551615 9223372036854775807; do
    C=$(copy "time$t")
    head -n "$IN_LAST" "$BASE/events.jsonl" > "$C/events.jsonl"
    echo "{\"seq\":$IN_LAST,\"t_ns\":$t,\"kind\":\"warning\",\"message\":\"x\"}" >> "$C/events.jsonl"
    refuses "a journal time of $t ns" "$C" "beyond 30 days"
done
C=$(copy trial99)
head -n "$IN_LAST" "$BASE/events.jsonl" > "$C/events.jsonl"
T=$(sed -n "${IN_LAST}p" "$BASE/events.jsonl" | grep -o '"t_ns":[0-9]*' | cut -d: -f2)
echo "{\"seq\":$IN_LAST,\"t_ns\":$((T + 1)),\"kind\":\"trial_end\",\"trial\":99,\"stimulus_onset_ns\":0,\"frames_on_disk\":0}" >> "$C/events.jsonl"
refuses "trial_end of trial 99 (the schedule has 4)" "$C" "which the schedule"

# 6. Termination signals mid-run: the lens safe, session_end journaled, 128 + signal.
for sig in TERM HUP QUIT INT; do
    "$ACCOM" run protocol.toml --sim --speed 1 --subject "sig$sig" --out sessions \
        >/dev/null 2>"sig$sig.err" &
    RUN=$!
    for _ in $(seq 200); do
        S=$(ls -d sessions/sig$sig/*/ 2>/dev/null | head -n 1)
        [ -n "$S" ] && grep -q '"kind":"trial_end"' "$S/events.jsonl" 2>/dev/null && break
        sleep 0.05
    done
    kill -s "$sig" "$RUN"; wait "$RUN"; CODE=$?
    S=$(session_of "sessions/sig$sig")
    EXPECT=$((128 + $(kill -l "$sig")))
    kinds "$S/events.jsonl" | grep -q '^lens_safe$' && [ "$(last_kind "$S/events.jsonl")" = session_end ] \
        && [ "$CODE" = "$EXPECT" ] && "$ACCOM" -q run --resume "$S" >/dev/null 2>&1
    verdict "SIG$sig during a run" $? "exit $CODE (expected $EXPECT), lens_safe and session_end journaled, resumed to complete"
done

# Kill -9 after the last trial_end: resume closes the session and writes trials.csv.
C=$(copy afterlast)
LAST_END=$(grep -n '"kind":"trial_end"' "$BASE/events.jsonl" | tail -n 1 | cut -d: -f1)
head -n "$LAST_END" "$BASE/events.jsonl" > "$C/events.jsonl"; rm "$C/trials.csv"
"$ACCOM" -q run --resume "$C" >/dev/null 2>&1; CODE=$?
[ "$CODE" = 0 ] && [ -f "$C/trials.csv" ] && [ "$(last_kind "$C/events.jsonl")" = session_end ] \
    && kinds "$C/events.jsonl" | tail -n 5 | grep -q '^lens_safe$'
verdict "kill after the last trial_end, then resume" $? "exit $CODE; lens_safe, session_end and trials.csv written"

# 7. A FIFO as protocol, rig, spec: refused at once.
mkfifo fifo.toml
for args in "run fifo.toml --sim --subject f --out fifo-sessions" \
            "run protocol.toml --rig fifo.toml --subject f --out fifo-sessions" \
            "stimuli build fifo.toml"; do
    # shellcheck disable=SC2086
    OUT=$(timeout 10 "$ACCOM" $args 2>&1); CODE=$?
    [ "$CODE" = 2 ] && grep -q 'not a regular file' <<<"$OUT" && [ ! -e fifo-sessions ]
    verdict "a FIFO: accom $args" $? "exit $CODE: $OUT"
done

# 8. A session on a read-only medium: extract, export and replay into --out.
mkdir ro
if [ "$(id -u)" = 0 ] && mount -t tmpfs none ro 2>/dev/null; then
    cp -r "$BASE" ro/s && mount -o remount,ro ro; MEDIUM="a read-only tmpfs"
else
    cp -r "$BASE" ro/s && chmod -R a-w ro/s; MEDIUM="a copy without write permission"
fi
DONE=""
"$ACCOM" -q extract ro/s --out out/frames.csv >ro.log 2>&1 && DONE="extract" \
    && "$ACCOM" -q export ro/s --out out/export >>ro.log 2>&1 && DONE="$DONE, export" \
    && "$ACCOM" -q replay ro/s --sim --out out/replay >>ro.log 2>&1 && DONE="$DONE, replay" \
    && [ -f out/export/traces.csv ] && [ -f out/replay/report.md ] \
    && cmp -s out/frames.csv "$BASE/derived/frames.csv"
verdict "extract, export, replay of a session on $MEDIUM" $? \
    "${DONE:-nothing} wrote to --out (the frames as from the original)$(grep -m1 '^accom:' ro.log | sed 's/^/; /')"
umount ro 2>/dev/null

# 9. Resume of a session another accom version wrote.
OURS=$("$ACCOM" --version | awk '{print $2}')
version_copy() {
    local c; c=$(copy "$1")
    sed -i "s/accom_version = \"$OURS\"/accom_version = \"$2\"/" "$c/session.toml"
    head -n "$IN_LAST" "$BASE/events.jsonl" > "$c/events.jsonl"
    echo "$c"
}
C=$(version_copy older 0.0.1)
OUT=$("$ACCOM" run --resume "$C" 2>&1); CODE=$?
[ "$CODE" = 0 ] && grep -q 'by accom 0.0.1' <<<"$OUT" && grep -q '"earlier_runs_by_other_versions":\["0.0.1"\]' "$C/events.jsonl"
verdict "resume of a session an earlier accom ran" $? "exit $CODE, named on the terminal and in session_resume"
C=$(version_copy later 99.0.0)
refuses "resume of a session a later accom ran" "$C" "later than this accom"

# 10. calibrate with a frame listed twice, or one the clip lacks.
CAL=$ROOT/tests/data/autorefractor-samples/cal611
for damage in twice missing; do
    cp "$CAL/TRUTH.csv" "truth-$damage.csv"
    if [ "$damage" = twice ]; then sed -n 2p "$CAL/TRUTH.csv" >> "truth-$damage.csv"
    else echo "99999,0.5,5.0" >> "truth-$damage.csv"; fi
    OUT=$("$ACCOM" calibrate --frames "$CAL/frames" --truth "truth-$damage.csv" --out "cal-$damage.toml" 2>&1); CODE=$?
    [ "$CODE" = 2 ] && grep -q 'line' <<<"$OUT" && [ ! -e "cal-$damage.toml" ]
    verdict "calibrate: a truth frame $damage" $? "exit $CODE: $(head -c 160 <<<"$OUT")"
done

# The monitor's Host check (DNS rebinding).
"$ACCOM" run protocol.toml --sim --speed 1 --subject host --out sessions \
    --monitor 127.0.0.1:0 2>host.err >/dev/null &
RUN=$!
for _ in $(seq 100); do PORT=$(port_of host.err); [ -n "$PORT" ] && break; sleep 0.1; done
status_for() {
    exec {H}<>"/dev/tcp/127.0.0.1/$PORT"
    printf 'GET /api/state HTTP/1.1\r\nHost: %s\r\nConnection: close\r\n\r\n' "$1" >&"$H"
    head -n 1 <&"$H" | awk '{print $2}'
    exec {H}>&-
}
EVIL=$(status_for "evil.example:$PORT"); LOCAL=$(status_for "localhost:$PORT")
wait "$RUN"
[ "$EVIL" = 403 ] && [ "$LOCAL" = 200 ]
verdict "a request naming another host (DNS rebinding)" $? "Host evil.example: $EVIL; Host localhost: $LOCAL"

# Nothing recorded was lost: the base session still has all its frames.
[ "$(ls "$BASE/frames" | grep -c '\.png$')" = "$FRAMES" ]
verdict "the base session untouched" $? "$FRAMES frames"

echo
echo "| case | verdict | what happened |"
echo "|---|---|---|"
printf '%s\n' "${RESULTS[@]}"
exit $FAILED
