#!/usr/bin/env bash
# Builds the image ntm:local from nothing: the release binaries (built here, as the main
# job builds them), the bundled models beside them (where the binaries look for weights)
# and the shared libraries `ldd` says they link, at the same paths, into FROM scratch.
# Works on any Linux host with the Rust toolchain and a Docker engine; pulls nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=${CARGO_TARGET_DIR:-target}
TAG=${TAG:-ntm:local}

cargo build --release --locked --workspace --all-targets
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
root="$stage/rootfs"
mkdir -p "$root/usr/local/bin" "$root/out" "$root/tmp"
bins=("$TARGET/release/coordinator" "$TARGET/release/agent-sim")
cp "${bins[@]}" "$root/usr/local/bin/"
cp -r models/weights "$root/usr/local/bin/weights"
# `ldd` lines: "libx.so => /path/libx.so (addr)" and "	/lib64/ld-linux-x86-64.so.2 (addr)".
for lib in $(ldd "${bins[@]}" | awk '$2 == "=>" && $3 ~ /^\// { print $3 } $1 ~ /^\// && $1 !~ /:$/ { print $1 }' | sort -u); do
    mkdir -p "$root$(dirname "$lib")"
    cp -L "$lib" "$root$lib"
done
cp Dockerfile "$stage/Dockerfile"
docker build --quiet --tag "$TAG" "$stage" >/dev/null
echo "built $TAG ($(du -sh "$root" | cut -f1) of files)"
