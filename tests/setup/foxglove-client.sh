#!/usr/bin/env bash
# Installs the third-party Foxglove WebSocket client of tests/tests/foxglove_client.rs: the npm
# packages @foxglove/ws-protocol (Foxglove's own FoxgloveClient) and ws (Node 20 has no global
# WebSocket), pinned below, into PREFIX (default target/foxglove-client) with `npm install
# --prefix`. Once: a stamp file holds the pins, and the install is redone when they change.
# Needs node (18 or newer) and npm (installed from Debian by tests/setup/debian-packages.sh where
# they are missing), and the npm registry (or a configured mirror or cache).
set -euo pipefail
cd "$(dirname "$0")/../.."
prefix="${1:-target/foxglove-client}"
pins=("@foxglove/ws-protocol@0.8" "ws@8")
stamp="$prefix/dynav-pins.stamp"
want="${pins[*]}"

installed() {
    [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] &&
        [ -f "$prefix/node_modules/@foxglove/ws-protocol/package.json" ] &&
        [ -f "$prefix/node_modules/ws/package.json" ]
}

mkdir -p "$prefix"
# One install at a time (test binaries may run side by side).
exec 9>"$prefix.lock"
if command -v flock >/dev/null; then flock 9; fi
if installed; then
    exit 0
fi
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
    # Debian's nodejs and npm, as root or with password-less sudo.
    bash tests/setup/debian-packages.sh node >&2 || {
        echo "foxglove-client.sh: node or npm not found and not installable: install Node.js 18 or newer with npm" >&2
        exit 1
    }
fi
major="$(node -p 'process.versions.node.split(".")[0]')"
if [ "$major" -lt 18 ]; then
    echo "foxglove-client.sh: Node.js $(node --version) is too old: 18 or newer is needed" >&2
    exit 1
fi
rm -f "$stamp"
npm install --prefix "$prefix" --no-audit --no-fund --loglevel=error "${pins[@]}"
printf '%s' "$want" >"$stamp"
echo "foxglove-client.sh: installed ${want} into $prefix"
