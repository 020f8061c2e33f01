#!/usr/bin/env bash
# The dashboard in headless Chromium: run by .ci/run (as root on a clean clone), or by hand.
#
# Installs Debian's `chromium` and `chromium-driver` with apt-get when either is missing, then
# runs the browser test (tests/browser/tests/dashboard_chromium.rs, #[ignore]d in a plain
# `cargo test` because it needs them). The test itself starts the cloud and a small fleet
# in-process and chromedriver on a free loopback port, and stops all three whatever the
# outcome. Screenshots go to $EMS_SCREENSHOT_DIR (e.g. docs/dashboard to refresh the README's)
# or, by default, under target/tmp/dashboard.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"

if ! command -v chromedriver >/dev/null 2>&1 || ! command -v chromium >/dev/null 2>&1; then
  echo "chromium/chromedriver not found: installing the Debian packages"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
fi
echo "$(chromium --version 2>/dev/null || echo chromium), $(chromedriver --version | head -n 1)"

if [ -n "${EMS_SCREENSHOT_DIR:-}" ]; then
  mkdir -p "$EMS_SCREENSHOT_DIR"
  EMS_SCREENSHOT_DIR="$(cd "$EMS_SCREENSHOT_DIR" && pwd)"
  export EMS_SCREENSHOT_DIR
fi
cargo test -p ems-browser --locked --test dashboard_chromium -- --ignored chromium
