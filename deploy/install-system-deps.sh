#!/usr/bin/env bash
# System packages the test suite needs that PyPI does not ship: Debian's headless Chromium
# (the browser test drives it; no browser is ever downloaded at run time).
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
else
  echo "install-system-deps: chromium missing; install Debian's 'chromium' package (needs root)" >&2
  exit 1
fi
