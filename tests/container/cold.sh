#!/usr/bin/env bash
# A fresh machine's first run of the images, measured on this one without touching its podman
# state: a clean clone of HEAD, an empty podman storage (no images, no layers) and an empty
# build-cache directory (no cargo registry or target), then deploy/container/build.sh and
# tests/container/run.sh. Prints the two times and the total; removes the clone and the storage
# on exit, pass or fail.
#
#   tests/container/cold.sh          # as root, like build.sh; ~7 min on 2 idle cores
#
# What it cannot make fresh is the host itself: podman, runc and mmdebstrap stay installed (on a
# machine without them build.sh installs them first; README "Deployment" gives that time).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
COLD="$(mktemp -d /var/tmp/ems-cold-XXXXXX)"
cleanup() {
  # Anything the run left mounted in the throwaway storage, then the storage itself.
  grep -o " $COLD/[^ ]*" /proc/mounts | sort -r | xargs -r -n1 umount -l 2>/dev/null || true
  rm -rf "$COLD"
}
trap cleanup EXIT
mkdir -p "$COLD/graph" "$COLD/run" "$COLD/tmp"
cat >"$COLD/storage.conf" <<EOF
[storage]
driver = "overlay"
graphroot = "$COLD/graph"
runroot = "$COLD/run"
EOF
# podman and buildah read the storage from CONTAINERS_STORAGE_CONF; buildah keeps the
# RUN --mount=type=cache directories under TMPDIR.
export CONTAINERS_STORAGE_CONF="$COLD/storage.conf" TMPDIR="$COLD/tmp"
git clone -q "$ROOT" "$COLD/src"
cd "$COLD/src"
echo "cold run of $(git rev-parse --short HEAD) in $COLD"
t0=$SECONDS
deploy/container/build.sh
t_build=$((SECONDS - t0))
t1=$SECONDS
tests/container/run.sh
t_test=$((SECONDS - t1))
echo "cold run: build.sh ${t_build} s, container test ${t_test} s, total $((SECONDS - t0)) s"
