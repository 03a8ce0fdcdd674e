#!/usr/bin/env bash
# Vendors uPlot (MIT, https://github.com/leeoniya/uPlot) into crates/rig-http/assets/vendor/
# from the npm registry: the minified IIFE build, its style sheet and the licence. The files
# are committed and embedded in the binaries (include_str!), so the page needs no network and
# no CDN; run this only to change the version. Checks the tarball's integrity against npm's.
set -euo pipefail
version="${1:-1.6.32}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
dest="$here/../../crates/rig-http/assets/vendor"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cd "$tmp"
want=$(npm view "uplot@$version" dist.integrity)
npm pack --silent "uplot@$version" >/dev/null
tgz="uplot-$version.tgz"
got="sha512-$(openssl dgst -sha512 -binary "$tgz" | base64 -w0)"
if [ "$got" != "$want" ]; then
    echo "vendor-uplot: integrity mismatch: npm says $want, tarball is $got" >&2
    exit 1
fi
tar -xzf "$tgz"
mkdir -p "$dest"
cp package/dist/uPlot.iife.min.js "$dest/uPlot.iife.min.js"
cp package/dist/uPlot.min.css "$dest/uPlot.min.css"
cp package/LICENSE "$dest/uPlot.LICENSE"
echo "uplot $version $want" >"$dest/uPlot.VERSION"
ls -l "$dest"
