#!/usr/bin/env bash
# What the tests run besides the binaries, installed from the distribution
# (Debian/Ubuntu, apt-get, as root) only where missing:
#   python3    the run log's reader (scripts/runlog.py)
#   prlimit, setpriv (util-linux)  a refused realtime priority
#   chromium   replay.html in a headless browser
#   ip, tc (iproute2)  the emulated hosts of tests/tests/hosts.rs (root only)
# Called by .ci/run; README.md names it.
set -euo pipefail
missing=()
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
command -v python3 >/dev/null 2>&1 || missing+=(python3)
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
{ command -v prlimit && command -v setpriv; } >/dev/null 2>&1 || missing+=(util-linux)
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing: ${missing[*]}"
  apt-get update -qq && apt-get install -y -qq "${missing[@]}"
fi
