#!/usr/bin/env bash
# Builds the official Zenoh router, zenohd, with its REST and storage-manager
# plugins, at the version of the zenoh crate this project builds with, into a
# cache directory, once; prints zenohd's path (the plugins are in ../lib).
#
#   deploy/zenohd.sh                 # -> ~/.cache/formation/zenohd/bin/zenohd
#   ZENOHD_ROOT=/opt/zenohd deploy/zenohd.sh
#   "$(deploy/zenohd.sh)" -c deploy/router.json5
#
# zenohd loads a plugin only if it was built by the same rustc against the same
# zenoh with the same features, and `cargo install` builds no libraries, so the
# three crates are built in one workspace from their crates.io sources: one zenoh
# for all. About 7 minutes on 2 cores; later calls find the build and return at once.
set -euo pipefail
cd "$(dirname "$0")/.."

# The version Cargo.toml pins, so that router and agents speak the same protocol.
version=$(sed -n 's/^zenoh = { version = "=\([0-9.]*\)".*/\1/p' Cargo.toml)
if [ -z "$version" ]; then
    echo "cannot read the zenoh version from Cargo.toml" >&2
    exit 1
fi
root=${ZENOHD_ROOT:-${XDG_CACHE_HOME:-$HOME/.cache}/formation/zenohd}
bin="$root/bin/zenohd"
crates=(zenohd zenoh-plugin-rest zenoh-plugin-storage-manager)
libs=(libzenoh_plugin_rest.so libzenoh_plugin_storage_manager.so)
# The agents' fix of zenoh-link-tls goes into the router too; a build from
# before the fix, or from another version of it, is built again.
patch="$PWD/third_party/zenoh-link-tls"
stamp="$root/patched"
patch_sum=$(cat "$patch/Cargo.toml" "$patch/src/"*.rs | cksum)
built() {
    [ -x "$bin" ] && "$bin" --version 2>/dev/null | grep -q "v$version" || return 1
    [ "$(cat "$stamp" 2>/dev/null)" = "$patch_sum" ] || return 1
    for lib in "${libs[@]}"; do [ -f "$root/lib/$lib" ] || return 1; done
}
if built; then
    echo "$bin"
    exit 0
fi
echo "building zenohd $version and its REST and storage plugins into $root (about 7 minutes)" >&2
build="$root/build"
rm -rf "$build/fetch" "$build/ws"
mkdir -p "$build/fetch/src" "$build/ws" "$root/bin" "$root/lib"

# Cargo downloads the three crates (zenohd has no library: only fetched, never linked).
{
    printf '[package]\nname = "fetch"\nversion = "0.0.0"\nedition = "2021"\n[dependencies]\n'
    for c in "${crates[@]}"; do printf '%s = "=%s"\n' "$c" "$version"; done
} > "$build/fetch/Cargo.toml"
touch "$build/fetch/src/lib.rs"
cargo fetch --quiet --manifest-path "$build/fetch/Cargo.toml" >&2
cache="${CARGO_HOME:-$HOME/.cargo}/registry/cache"
members=()
for c in "${crates[@]}"; do
    crate=$(find "$cache" -name "$c-$version.crate" | head -n 1)
    if [ -z "$crate" ]; then
        echo "cargo did not fetch $c $version" >&2
        exit 1
    fi
    tar -xzf "$crate" -C "$build/ws"
    members+=("\"$c-$version\"")
done
(IFS=,; printf '[workspace]\nmembers = [%s]\nresolver = "2"\n' "${members[*]}") > "$build/ws/Cargo.toml"
printf '[patch.crates-io]\nzenoh-link-tls = { path = "%s" }\n' "$patch" >> "$build/ws/Cargo.toml"
# zenohd's own lock pins what the router is built from; cargo adds the plugins' rest.
cp "$build/ws/zenohd-$version/Cargo.lock" "$build/ws/Cargo.lock"
CARGO_TARGET_DIR="$build/target" cargo build --release --manifest-path "$build/ws/Cargo.toml" >&2
cp "$build/target/release/zenohd" "$bin"
for lib in "${libs[@]}"; do cp "$build/target/release/$lib" "$root/lib/"; done
echo "$patch_sum" > "$stamp"
built || { echo "the build did not give zenohd $version and its plugins" >&2; exit 1; }
rm -rf "$build/target"
"$bin" --version >&2
echo "$bin"
