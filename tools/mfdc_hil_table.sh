#!/usr/bin/env bash
# docs/mfdc.md's lockstep table: collect with `heli-hil --probe`, train with
# heli-train-mfdc, fly iPD and the learned iPD-MFDDC on circle, square and harmonic, over a
# real bus against heli-devsim in lockstep, a fresh device for every flight (uncertain
# plant; its noise and disturbance seed is run.seed, 2024). Deterministic: a rerun gives the
# same figures. Environment: BUS (default udp_multicast:239.74.100.1), BIN (.venv/bin), OUT
# (results/mfdc-hil).
set -euo pipefail
BUS=${BUS:-udp_multicast:239.74.100.1}
BIN=${BIN:-.venv/bin}
OUT=${OUT:-results/mfdc-hil}
mkdir -p "$OUT"
fly() {  # one lockstep flight on a fresh device, once its control socket answers
    "$BIN/heli-devsim" --bus "$BUS" --lockstep --scenario uncertain >/dev/null &
    local dev=$! tries=0
    trap 'kill "$dev" 2>/dev/null || true' RETURN
    until "$BIN/heli-devsim" status --bus "$BUS" >/dev/null 2>&1; do
        tries=$((tries + 1)); [ "$tries" -lt 100 ] || { echo "no device" >&2; return 1; }
        sleep 0.1
    done
    "$BIN/heli-hil" --bus "$BUS" --lockstep --no-telemetry "$@" || true
}
fly --probe --log "$OUT/probe.csv"
"$BIN/heli-train-mfdc" --data "$OUT/probe.csv" --out "$OUT/rig.yaml"
for ref in circle square harmonic; do
    fly --controller ipd --reference "$ref" --duration 40 | grep -E "^heli-hil|J_IAE"
    fly --controller ipd_mfdc --weights "$OUT/rig.yaml" --reference "$ref" --duration 40 |
        grep -E "^heli-hil|J_IAE"
done
