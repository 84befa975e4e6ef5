#!/usr/bin/env bash
# Refresh web/vendor/ from the npm registry at the versions pinned in package.json and
# package-lock.json (the binary embeds web/vendor/; building kpde needs no npm).
set -euo pipefail
cd "$(dirname "$0")"
npm ci --no-audit --no-fund
cp node_modules/uplot/dist/uPlot.iife.min.js node_modules/uplot/dist/uPlot.min.css vendor/
cp node_modules/uplot/LICENSE vendor/LICENSE-uPlot.txt
rm -rf node_modules
echo "web/vendor: uPlot $(node -p "require('./package-lock.json').packages['node_modules/uplot'].version")"
