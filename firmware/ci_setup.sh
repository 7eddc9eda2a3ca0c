#!/usr/bin/env bash
# Installs the Debian packages the AVR firmware build and its simavr tests need
# (firmware/Makefile, tests/hardware/test_firmware_avr.py). Idempotent: does nothing when
# they are all there. Run as root (CI) or with sudo.
set -euo pipefail
PACKAGES=(gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev libelf-dev pkg-config make gcc g++)
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "firmware/ci_setup.sh: all present (${PACKAGES[*]})"
  exit 0
fi
echo "firmware/ci_setup.sh: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "firmware/ci_setup.sh: installed ${missing[*]}"
