#!/usr/bin/env bash
# The whole pipeline on the bundled samples: `make demo` runs it as
#   bash samples/pipeline.sh SAMPLES_DIR OUT_DIR PIXART
set -euo pipefail
S=${1:-samples}
OUT=${2:-out}
PIXART=${3:-pixart}
RIG="$S/rig.json"
mkdir -p "$OUT"

run() { echo "+ pixart $*" >&2; "$PIXART" "$@"; }

run capture --rig "$RIG" --from-log "$S/capture.log.gz" -o "$OUT/raw.json"
run filter "$OUT/raw.json" --rig "$RIG" -o "$OUT/blinks.json"
run merge "$OUT/blinks.json" --rig "$RIG" -o "$OUT/sets.json"
run job --rig "$RIG" "$OUT/sets.json" -o "$OUT/job.json"
# A rejected calibration exits 4 but is still written: the demo shows it and carries on.
rc=0; run solve "$OUT/job.json" -o "$OUT/result.json" --max-rms 1.0 || rc=$?
if [ "$rc" -ne 0 ] && [ "$rc" -ne 4 ]; then exit "$rc"; fi
for fmt in json opencv ros pixart-ros visgeom; do
  run export "$OUT/result.json" --format "$fmt" -o "$OUT/export/$fmt"
done
run localize "$OUT/blinks.json" --calib "$OUT/result.json" -o "$OUT/points.json"
run report "$OUT/result.json" --sets "$OUT/sets.json" --localize "$OUT/points.json" -o "$OUT/report.html"
echo "demo: wrote $OUT/ (open $OUT/report.html)" >&2
