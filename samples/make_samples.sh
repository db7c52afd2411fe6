#!/usr/bin/env bash
# Regenerate the bundled samples: `make samples` runs `bash samples/make_samples.sh PIXART`.
#
#   samples/rig.json         the 4-camera lab as a user describes it (hand-written, committed; this
#                            script only checks that it still equals `pixart simulate --preset ceiling4`)
#   samples/capture.log.gz   a simulated candump -L capture of 80 presses (seed 2026, default faults:
#                            single-sample jumps, lost frames, some presses starting while moving)
#   samples/truth.json       the simulator's ground truth for that capture
#   ...                      the later stages' outputs (appended below by the lead)
set -euo pipefail

PIXART="${1:-pixart}"
# absolute, since the later stages run from inside samples/ (make passes .venv/bin/pixart)
PIXART="$(cd "$(dirname "$(command -v "$PIXART")")" && pwd)/$(basename "$PIXART")"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SEED=2026
PRESSES=80
WORK="$(mktemp -d "${TMPDIR:-/tmp}/pixart-samples.XXXXXX")"
trap 'rm -rf "$WORK"' EXIT

# The Python beside the pixart executable (the venv's, with pixart_cli), else python3: compares rigs.
PY="$(dirname "$(command -v "$PIXART")")/python"
[ -x "$PY" ] || PY=python3

# --- simulate (issue 3) -----------------------------------------------------------------------
"$PIXART" simulate --preset ceiling4 --out "$WORK/sim" --presses "$PRESSES" --seed "$SEED" --gzip
"$PY" - "$WORK/sim/rig.json" "$HERE/rig.json" <<'PYEOF'
import json, sys
from pixart_cli.models.rig import Rig
made, committed = (Rig.model_validate(json.load(open(p))) for p in sys.argv[1:3])
if made != committed:
    sys.exit(f"make_samples: {sys.argv[2]} differs from `pixart simulate --preset ceiling4`; "
             "update one of them")
PYEOF
cp "$WORK/sim/capture.log.gz" "$HERE/capture.log.gz"
cp "$WORK/sim/truth.json" "$HERE/truth.json"
chmod 644 "$HERE/capture.log.gz" "$HERE/truth.json"
"$PIXART" validate "$HERE/rig.json" "$HERE/truth.json"

# --- later stages (capture, filter, merge, job, solve, export, report): lead appends below ------
# ==== BEGIN later stages ====
# Every stage's output on the sample capture, run from inside samples/ so the paths recorded in the
# files are relative and stable. The big intermediate raw.json and the report are not kept.
rm -rf "$HERE/out"
(cd "$HERE" && bash ./pipeline.sh . out "$(command -v "$PIXART")")
rm -rf "$HERE/out/raw.json" "$HERE/out/export" "$HERE/out/report.html"
chmod -R u+rw,go+r "$HERE/out"
"$PIXART" validate "$HERE"/out/{blinks,sets,job,result,points}.json
# ==== END later stages ====
