#!/usr/bin/env bash
# Installs what the browser test (tests/browser/run.sh) needs: Debian's `chromium` and, in
# tests/browser/node_modules, `playwright-core` (the driver only; it uses /usr/bin/chromium and
# downloads no browser). Idempotent: does nothing for parts already present.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
browser_dir="$here/../../tests/browser"

if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install-chromium: chromium is missing and this is not root; run: sudo $0" >&2
        exit 1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
chromium --version

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install-chromium: node/npm missing; install Debian's nodejs and npm" >&2
        exit 1
    fi
    apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
fi

if [ ! -f "$browser_dir/node_modules/playwright-core/package.json" ]; then
    # PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD: playwright-core downloads nothing anyway; be explicit.
    (cd "$browser_dir" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm install --no-audit --no-fund --silent)
fi
node -e "console.log('playwright-core', require('$browser_dir/node_modules/playwright-core/package.json').version)"
