#!/usr/bin/env bash
# Soak: `afg run` over FRAMES synthetic frames with the tiny random model, resident memory sampled along the way.
# Passes when the run exits 0, trajectory.txt holds FRAMES finite poses, summary.json exists, and the resident set
# after the first tenth of the frames is within 1% + 256 KiB of the resident set at the end (memory held flat).
#   tests/hardening/soak.sh path/to/afg FRAMES OUTDIR [extra afg run options]
# Writes OUTDIR/rss.csv (milliseconds, frames done, VmRSS kB, VmHWM kB).
set -uo pipefail
afg=$1 frames=$2 out=$3
shift 3
rm -rf "$out"
mkdir -p "$out"
run="$out/run"
# Under AddressSanitizer, freed blocks sit in a quarantine (256 MiB by default) that would read as growth here.
export ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}quarantine_size_mb=2"
start=$(date +%s%N)
"$afg" run --random tiny --seed 1 --input "synthetic:room,frames=$frames,static=$((frames / 2)):$((frames / 2 + frames / 10)),size=64x48,seed=1" \
  --size 64 --rule afg-pose --quiet --out "$run" "$@" >"$out/stdout" 2>"$out/stderr" &
pid=$!
echo "ms,frames,rss_kb,hwm_kb" >"$out/rss.csv"
while kill -0 "$pid" 2>/dev/null; do
  rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null)
  hwm=$(awk '/^VmHWM:/ {print $2}' "/proc/$pid/status" 2>/dev/null)
  done_frames=$(grep -vc '^#' "$run/trajectory.txt" 2>/dev/null)
  [ -n "$rss" ] && echo "$(( ($(date +%s%N) - start) / 1000000 )),${done_frames:-0},$rss,$hwm" >>"$out/rss.csv"
  sleep 0.25
done
wait "$pid"
rc=$?
elapsed_ms=$(( ($(date +%s%N) - start) / 1000000 ))
fail() { echo "soak FAIL: $*" >&2; sed 's/^/    /' "$out/stderr" | tail -5 >&2; exit 1; }
[ "$rc" -eq 0 ] || fail "afg run exited $rc"
[ -f "$run/summary.json" ] || fail "no summary.json"
lines=$(grep -vc '^#' "$run/trajectory.txt")
[ "$lines" -eq "$frames" ] || fail "trajectory.txt has $lines poses, expected $frames"
awk '!/^#/ { if (NF != 8) exit 1; for (i = 1; i <= 8; ++i) if ($i !~ /^-?[0-9.]+(e[-+]?[0-9]+)?$/) exit 1 }' \
  "$run/trajectory.txt" || fail "trajectory.txt has a malformed or non-finite line"
# RSS once a tenth of the frames is done vs the last sample while frames were still streaming (the end of the run,
# which reads trajectory.txt and groundtruth.txt back for the ATE of summary.json, is reported separately).
awk -F, -v f="$frames" -v el="$elapsed_ms" '
  NR > 1 { if (!early && $2 >= f / 10) early = $3; if ($2 < f) { last = $3; at = $2 } final = $3; if ($4 > hwm) hwm = $4; n++ }
  END {
    if (!early) { print "soak: skipped: too few RSS samples to compare (run too short)"; exit 77 }
    printf "soak: %d frames in %.1f s (%.0f frames/s), %d samples; RSS at frame >= %d: %.1f MiB, at frame %d: %.1f MiB, " \
           "last sample: %.1f MiB, peak (VmHWM): %.1f MiB\n",
           f, el / 1000, f * 1000 / el, n, f / 10, early / 1024, at, last / 1024, final / 1024, hwm / 1024
    if (last > early * 1.01 + 256) { print "soak FAIL: resident memory grew while streaming" > "/dev/stderr"; exit 1 }
  }' "$out/rss.csv"
