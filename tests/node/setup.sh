#!/usr/bin/env bash
# The Foxglove apps' own code for tests/test_foxglove_apps.py, from the npm registry:
# @foxglove/ws-protocol's client (and ws, its WebSocket for node), and the app's JSON
# Schema reader, extracted verbatim from the published @foxglove/studio-base bundle.
# Idempotent: does nothing when both are here. Needs node and npm.
set -euo pipefail
cd "$(dirname "$0")"
STUDIO=@foxglove/studio-base@1.48.0
if [ ! -d node_modules/@foxglove/ws-protocol ] || [ ! -d node_modules/ws ]; then
    npm ci --no-audit --no-fund --loglevel=error
fi
if [ ! -f vendor/parseJsonSchema.cjs ]; then
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    npm pack --silent --pack-destination "$tmp" "$STUDIO" >/dev/null
    tar -xzf "$tmp"/foxglove-studio-base-*.tgz -C "$tmp" package/assets/index.js
    mkdir -p vendor
    node extract_reader.mjs "$tmp/package/assets/index.js" vendor/parseJsonSchema.cjs
fi
