#!/usr/bin/env bash
# System packages and network setup for the Aravis camera tests (tests/test_aravis.py) and the console's
# browser tests, on Debian, as root.
# Idempotent. Not root (or not Debian): says what it skipped and exits 0; those tests then skip with the reason.
set -euo pipefail

if [ "$(id -u)" -ne 0 ]; then
    echo "system-deps.sh: not root: skipped installing the Aravis test packages and adding 127.0.0.2/8 to lo (the Aravis tests will skip)"
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "system-deps.sh: no apt-get (not Debian): skipped installing the Aravis test packages and adding 127.0.0.2/8 to lo"
    exit 0
fi

# aravis-tools           arv-fake-gv-camera-0.8, the two fake GigE Vision cameras the tests run
# gir1.2-aravis-0.8      the Aravis typelib (pulls libaravis-0.8-0) that `gi.repository.Aravis` loads
# libgirepository1.0-dev gobject-introspection-1.0.pc and headers: pip builds PyGObject<3.51 from source against it
# libcairo2-dev          cairo headers for pycairo, a dependency PyGObject builds with
# pkg-config             how the PyGObject and pycairo builds find those libraries
# gcc libc6-dev          the C compiler and libc headers those builds use (--no-install-recommends leaves libc6-dev out)
# python3-dev            Python.h, when the venv is made from Debian's python3 (a pyenv Python brings its own)
# iproute2               `ip`, to add 127.0.0.2 below and for the tests to check it
# chromium               the headless browser the console tests drive with Playwright (nothing downloads a browser)
packages="aravis-tools gir1.2-aravis-0.8 libgirepository1.0-dev libcairo2-dev pkg-config gcc libc6-dev python3-dev iproute2 chromium"
missing=$(for p in $packages; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || echo "$p"; done)
if [ -z "$missing" ]; then
    echo "system-deps.sh: Debian packages already installed"
else
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    # shellcheck disable=SC2086
    apt-get install -y -qq --no-install-recommends $missing
fi

# The second fake camera listens on 127.0.0.2; arv-fake-gv-camera needs it as an address of an interface.
if ip -o -4 addr show dev lo | grep -q ' 127\.0\.0\.2/'; then
    echo "system-deps.sh: 127.0.0.2 already on lo"
elif ip addr add 127.0.0.2/8 dev lo 2>/dev/null || ip -o -4 addr show dev lo | grep -q ' 127\.0\.0\.2/'; then
    echo "system-deps.sh: added 127.0.0.2/8 to lo"
else
    # e.g. a container without CAP_NET_ADMIN: the tests that need the second camera skip and say why
    echo "system-deps.sh: could not add 127.0.0.2/8 to lo (no CAP_NET_ADMIN?); the Aravis tests will skip" >&2
fi

# Aravis receives the stream on a UDP socket; a frame burst larger than the receive buffer arrives incomplete.
# The driver asks for 4 x the payload, which the kernel caps at net.core.rmem_max (Linux default 212992).
want=4194304
have=$(cat /proc/sys/net/core/rmem_max 2>/dev/null || echo 0)
if [ "$have" -ge "$want" ]; then
    echo "system-deps.sh: net.core.rmem_max already $have"
elif sysctl -q -w net.core.rmem_max=$want 2>/dev/null; then
    echo "system-deps.sh: net.core.rmem_max raised from $have to $want"
else
    echo "system-deps.sh: could not raise net.core.rmem_max from $have (not the host's network namespace?); large-frame tests will skip" >&2
fi
