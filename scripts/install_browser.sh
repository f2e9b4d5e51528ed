#!/usr/bin/env bash
# Installs the browser the annotation page's tests drive: Debian's chromium and chromium-driver
# (/usr/bin/chromium, /usr/bin/chromedriver). Idempotent: does nothing when both are there.
# Needs root (or sudo) and the Debian package archive; scripts/test.sh calls it when the browser
# is missing, so CI on a fresh clone gets it.
set -eo pipefail
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  exit 0
fi
if ! command -v apt-get > /dev/null; then
  echo '[browser] apt-get not found: install chromium and chromedriver yourself' >&2
  exit 1
fi
SUDO=''
if [ "$(id -u)" != 0 ]; then
  if command -v sudo > /dev/null && sudo -n true 2> /dev/null; then
    SUDO='sudo -n'
  else
    echo '[browser] not root and no password-less sudo: cannot install chromium' >&2
    exit 1
  fi
fi
echo '[browser] installing chromium and chromium-driver (apt-get)'
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends chromium chromium-driver
