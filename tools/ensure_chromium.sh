#!/usr/bin/env bash
# Headless Chromium renders the Meshcat replay in two tests (tests/test_replay.py; they skip
# without it). `make test` runs this: nothing when chromium is there; when it is missing, one
# line saying what happens, then Debian's package installed quietly (root with apt-get only;
# PALPATE_NO_CHROMIUM_INSTALL=1 skips it), or one line saying how to install it.
set -euo pipefail
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  exit 0
fi
if [ -z "${PALPATE_NO_CHROMIUM_INSTALL:-}" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "make test: chromium is missing; installing Debian's chromium with apt-get for the replay render tests (PALPATE_NO_CHROMIUM_INSTALL=1 skips this)" >&2
  log=$(mktemp)
  if ! (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >"$log" 2>&1; then
    tail -n 20 "$log" >&2
    echo "make test: chromium could not be installed (above); the replay render tests will be skipped" >&2
  fi
  rm -f "$log"
else
  echo "make test: chromium not found; the replay render tests will be skipped (install it: sudo apt-get install chromium)" >&2
fi
