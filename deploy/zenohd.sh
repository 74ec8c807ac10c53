#!/usr/bin/env bash
# Installs the official Zenoh router, zenohd, at the version of the zenoh crate
# this project builds with, under a cache directory, once; prints its path.
#
#   deploy/zenohd.sh                 # -> ~/.cache/formation/zenohd/bin/zenohd
#   ZENOHD_ROOT=/opt/zenohd deploy/zenohd.sh
#   "$(deploy/zenohd.sh)" -c deploy/router.json5
#
# The build takes about 5 minutes on 2 cores; later calls find it and return at once.
# zenohd's plugins (REST, storage) are shared libraries that this does not build.
set -euo pipefail
cd "$(dirname "$0")/.."

# The version is the one Cargo.toml pins, so router and agents speak the same protocol.
version=$(sed -n 's/^zenoh = { version = "=\([0-9.]*\)".*/\1/p' Cargo.toml)
if [ -z "$version" ]; then
    echo "cannot read the zenoh version from Cargo.toml" >&2
    exit 1
fi
root=${ZENOHD_ROOT:-${XDG_CACHE_HOME:-$HOME/.cache}/formation/zenohd}
bin="$root/bin/zenohd"
if [ -x "$bin" ] && "$bin" --version 2>/dev/null | grep -q "v$version"; then
    echo "$bin"
    exit 0
fi
echo "building zenohd $version into $root (about 5 minutes)" >&2
cargo install zenohd --version "$version" --locked --root "$root" >&2
"$bin" --version >&2
echo "$bin"
