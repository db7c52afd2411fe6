#!/usr/bin/env bash
# `make nightly`: two unattended nights on the bundled samples, into out/nightly/, then the history.
#   bash samples/nightly.sh PIXART
# Layout: out/nightly/{nightly.json, rig.json, logs/, calibrations/{runs/, current, current.txt,
# history.jsonl}}.
set -euo pipefail
PIXART=${1:-pixart}
S=$(cd "$(dirname "$0")" && pwd)
N=${OUT:-out}/nightly
rm -rf "$N"
mkdir -p "$N/logs"
cp "$S/nightly.json" "$S/rig.json" "$N/"
cp "$S/capture.log.gz" "$N/logs/night.log.gz"

night() {   # exit 0 accepted, 4 rejected (current kept): both are outcomes, not failures
  echo "+ pixart nightly --config $N/nightly.json --now $*" >&2
  rc=0; "$PIXART" nightly --config "$N/nightly.json" --now "$@" || rc=$?
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 4 ]; then exit "$rc"; fi
}
night 2026-01-01T03:15:00Z
# The samples hold one log: a second night on the same log is refused as stale (exit 1, a
# "failed" history line, as when the lab's logger dies) ...
echo "+ pixart nightly --config $N/nightly.json --now 2026-01-02T03:15:00Z  (same log: exit 1 expected)" >&2
rc=0; "$PIXART" nightly --config "$N/nightly.json" --now 2026-01-02T03:15:00Z || rc=$?
if [ "$rc" -ne 1 ]; then echo "expected exit 1 (stale log), got $rc" >&2; exit 1; fi
# ... unless replayed on purpose with --force.
night 2026-01-02T03:16:00Z --force
echo "history ($N/calibrations/history.jsonl), last runs:" >&2
"$PIXART" nightly --config "$N/nightly.json" --tail 5
if [ -e "$N/calibrations/current" ]; then
  echo "current -> $(readlink "$N/calibrations/current")" >&2
fi
# The stale night ran the notify command of nightly.json (here: `cat > last_alert.json`).
if [ -f "$N/last_alert.json" ]; then
  echo "alert of the stale night ($N/last_alert.json): $(head -c 160 "$N/last_alert.json")..." >&2
fi
# What a monitor sees (exit 0 healthy, 4 unhealthy) and what retention would remove.
echo "+ pixart nightly --config $N/nightly.json --status" >&2
"$PIXART" nightly --config "$N/nightly.json" --status --now 2026-01-02T04:00:00Z
echo "+ pixart nightly --config $N/nightly.json --prune --dry-run" >&2
"$PIXART" nightly --config "$N/nightly.json" --prune --dry-run --now 2026-01-02T04:00:00Z
