#!/usr/bin/env bash
# Install the system Chromium that tests/test_browser.py drives through Playwright's Python API.
# Playwright's own browser download (`playwright install`) is never used: the test launches
# executable_path=/usr/bin/chromium. Safe to call repeatedly (the Makefile calls it before tests).
#   - Chromium already at /usr/bin/chromium  -> nothing to do.
#   - running as root with apt-get           -> apt-get update && apt-get install -y chromium
#   - otherwise                              -> print how to install it; the browser test then skips.
# Always exits 0: a missing browser must skip one test, not break `make test`.
set -u
CHROMIUM=/usr/bin/chromium

if [ -x "$CHROMIUM" ]; then
    echo "install_chromium: $CHROMIUM present ($("$CHROMIUM" --version 2>/dev/null || echo 'version unknown'))"
    exit 0
fi
if [ "$(id -u)" != "0" ]; then
    echo "install_chromium: $CHROMIUM missing and not root; install it with: sudo apt-get install -y chromium" >&2
    echo "install_chromium: tests/test_browser.py will be skipped" >&2
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install_chromium: $CHROMIUM missing and apt-get not available; tests/test_browser.py will be skipped" >&2
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
if apt-get update && apt-get install -y --no-install-recommends chromium; then
    echo "install_chromium: installed $("$CHROMIUM" --version 2>/dev/null || echo chromium)"
else
    echo "install_chromium: apt-get could not install chromium; tests/test_browser.py will be skipped" >&2
fi
exit 0
