#!/usr/bin/env bash
# The Debian packages whose programs the test suite runs as real third-party peers, installed
# only where they are missing (so a second run does nothing):
#
#   prometheus  /usr/bin/prometheus: the Prometheus server that scrapes the services' /metrics
#               endpoints in services/dynav/tests/metrics_prometheus.rs.
#   node        node and npm (Debian's nodejs and npm): they run the npm Foxglove WebSocket client
#               of tests/tests/foxglove_client.rs (tests/setup/foxglove-client.sh).
#
# Usage: debian-packages.sh [prometheus] [node]   (no argument: both)
#
# Needs root (or sudo) and apt-get where something is missing. Without them it says what is
# missing and exits 1, and the test that needs the program fails with its own message.
set -euo pipefail

wanted=("$@")
[ ${#wanted[@]} -gt 0 ] || wanted=(prometheus node)

missing=()
for w in "${wanted[@]}"; do
    case "$w" in
    prometheus) [ -x /usr/bin/prometheus ] || missing+=(prometheus) ;;
    node)
        command -v node >/dev/null 2>&1 || missing+=(nodejs)
        command -v npm >/dev/null 2>&1 || missing+=(npm)
        ;;
    *)
        echo "debian-packages: unknown program group '$w' (prometheus, node)" >&2
        exit 2
        ;;
    esac
done

if [ ${#missing[@]} -eq 0 ]; then
    echo "debian-packages: nothing to install (${wanted[*]} present)"
    exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
    echo "debian-packages: ${missing[*]} missing and there is no apt-get on this machine" >&2
    exit 1
fi
as_root=()
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        as_root=(sudo -n)
    else
        echo "debian-packages: ${missing[*]} missing; installing needs root (or password-less sudo)" >&2
        exit 1
    fi
fi

echo "debian-packages: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
install() { "${as_root[@]}" apt-get install -y --no-install-recommends "${missing[@]}"; }
# A fresh image has no package lists: update them only when the install cannot find the package.
if ! install; then
    "${as_root[@]}" apt-get update
    install
fi
for w in "${wanted[@]}"; do
    case "$w" in
    prometheus)
        [ -x /usr/bin/prometheus ] || { echo "debian-packages: /usr/bin/prometheus still missing" >&2; exit 1; }
        /usr/bin/prometheus --version 2>&1 | head -n 1
        ;;
    node)
        command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1 ||
            { echo "debian-packages: node or npm still missing" >&2; exit 1; }
        echo "node $(node --version), npm $(npm --version)"
        ;;
    esac
done
