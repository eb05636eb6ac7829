#!/usr/bin/env bash
# The Debian packages whose programs the test suite runs as real third-party peers, installed
# only where they are missing (so a second run does nothing):
#
#   prometheus  /usr/bin/prometheus: the Prometheus server that scrapes the services' /metrics
#               endpoints in services/dynav/tests/metrics_prometheus.rs.
#
# Needs root (or sudo) and apt-get; the Prometheus test runs it where the program is missing. Without them it says what
# is missing and exits 1, and the test that needs the program fails with its own message.
set -euo pipefail

missing=()
[ -x /usr/bin/prometheus ] || missing+=(prometheus)

if [ ${#missing[@]} -eq 0 ]; then
    echo "debian-packages: nothing to install (prometheus present)"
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
[ -x /usr/bin/prometheus ] || { echo "debian-packages: /usr/bin/prometheus still missing" >&2; exit 1; }
/usr/bin/prometheus --version 2>&1 | head -n 1
