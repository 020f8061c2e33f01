#!/usr/bin/env bash
# Builds the container images with podman from the project's own Dockerfiles:
#   ems-cloud:local  (deploy/Dockerfile.cloud)
#   ems-bus:local    (deploy/Dockerfile.bus)
#   ems-postgres:local (deploy/container/Containerfile.postgres; the container test's database)
# and tags the first two `latest` too (the names deploy/compose.yaml and deploy/k8s use).
#
#   deploy/container/build.sh            # as root; installs podman, runc, mmdebstrap when missing
#
# The Dockerfiles start from public images: rust:1.95-slim-bookworm (the build stages; the
# runtime stages are `scratch`) and debian:bookworm-slim (ems-postgres).
# When those cannot be pulled (no registry reachable, as on the CI machine), this script makes
# local ones under the same short names from Debian packages (mmdebstrap) and this machine's own
# Rust toolchain, so the Dockerfiles build unchanged here and with Docker elsewhere:
#   localhost/debian:bookworm-slim     minbase Debian bookworm with ca-certificates;
#   localhost/rust:1.95-slim-bookworm  the same plus gcc, libc6-dev, pkg-config, the active
#                                      rustup toolchain and this machine's CA bundle (cargo
#                                      fetches crates through it).
# They are cached as images: a second run only rebuilds what changed (the cargo registry and
# target directory are podman build cache mounts, kept between builds).
#
# Environment: EMS_IMAGE_TAG (default `local`), EMS_PULL_TIMEOUT_S (default 20: how long to try
# the registry before making a base locally), EMS_REBUILD_BASES=1 (remake the local bases).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"

TAG="${EMS_IMAGE_TAG:-local}"
PULL_TIMEOUT_S="${EMS_PULL_TIMEOUT_S:-20}"
SUITE=bookworm
MIRROR=http://deb.debian.org/debian
SECURITY=http://deb.debian.org/debian-security

# This kernel: the default OCI runtime (crun) fails on its cgroup set-up; builds run the
# RUN steps with chroot isolation on the host network.
PODMAN=(podman --runtime runc --cgroup-manager cgroupfs)
BUILD=("${PODMAN[@]}" build --isolation chroot --network host --format docker
  --ulimit nofile=4096:4096 --ulimit nproc=4096:4096)

need() { # command package
  command -v "$1" >/dev/null 2>&1 || MISSING+=("$2")
}
MISSING=()
need podman podman
need runc runc
need mmdebstrap mmdebstrap
if [ "${#MISSING[@]}" -gt 0 ]; then
  echo "installing ${MISSING[*]} (Debian packages)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${MISSING[@]}" >/dev/null
fi

WORK="$(mktemp -d /tmp/ems-image-build-XXXXXX)"
trap 'rm -rf "$WORK"' EXIT

# Pulls IMAGE unless it is already here; false when it cannot be had from a registry.
have_or_pull() {
  local image="$1"
  podman image exists "$image" && return 0
  timeout "$PULL_TIMEOUT_S" podman pull -q "docker.io/library/$image" >/dev/null 2>&1
}

make_debian_base() { # image
  local image="$1" t0=$SECONDS
  echo "making $image locally (mmdebstrap $SUITE minbase)"
  mmdebstrap --quiet --variant=minbase --include=ca-certificates \
    --aptopt='Acquire::Retries "3"' \
    --customize-hook='rm -rf "$1"/var/cache/apt/* "$1"/usr/share/doc/* "$1"/usr/share/man/*' \
    "$SUITE" "$WORK/debian.tar" \
    "deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY $SUITE-security main"
  podman import -q --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["/bin/bash"]' "$WORK/debian.tar" "localhost/$image" >/dev/null
  rm -f "$WORK/debian.tar"
  echo "$image made in $((SECONDS - t0)) s"
}

make_rust_base() { # image
  local image="$1" t0=$SECONDS
  local want have sysroot
  want="$(sed -E 's/^rust:([0-9]+\.[0-9]+).*/\1/' <<<"$image")"
  sysroot="$(rustc --print sysroot)"
  have="$(rustc --version | awk '{print $2}')"
  case "$have" in
    "$want" | "$want".*) ;;
    *)
      echo "the Dockerfile wants $image but this machine's rustc is $have: install Rust $want" \
        "(rustup toolchain install $want) or make the Dockerfile's FROM match" >&2
      exit 1
      ;;
  esac
  echo "making $image locally (Debian $SUITE + gcc + the host toolchain $have from $sysroot)"
  mkdir -p "$WORK/toolchain"
  # The toolchain without its documentation (share/): rustc, cargo and the standard library.
  cp -a "$sysroot/bin" "$sysroot/lib" "$WORK/toolchain/"
  [ -d "$sysroot/libexec" ] && cp -a "$sysroot/libexec" "$WORK/toolchain/"
  mmdebstrap --quiet --variant=minbase --include=ca-certificates,gcc,libc6-dev,pkg-config \
    --aptopt='Acquire::Retries "3"' \
    --customize-hook='rm -rf "$1"/var/cache/apt/* "$1"/usr/share/doc/* "$1"/usr/share/man/*' \
    --customize-hook="cp -a '$WORK/toolchain' \"\$1/usr/local/rust\"" \
    --customize-hook='mkdir -p "$1"/usr/local/cargo/bin && for b in "$1"/usr/local/rust/bin/*; do ln -s "/usr/local/rust/bin/${b##*/}" "$1/usr/local/cargo/bin/${b##*/}"; done' \
    --customize-hook='cp /etc/ssl/certs/ca-certificates.crt "$1"/etc/ssl/certs/ca-certificates.crt' \
    "$SUITE" "$WORK/rust.tar" \
    "deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY $SUITE-security main"
  rm -rf "$WORK/toolchain"
  # The same environment as the official rust image.
  podman import -q \
    --change 'ENV RUSTUP_HOME=/usr/local/rustup' --change 'ENV CARGO_HOME=/usr/local/cargo' \
    --change 'ENV PATH=/usr/local/cargo/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["/bin/bash"]' "$WORK/rust.tar" "localhost/$image" >/dev/null
  rm -f "$WORK/rust.tar"
  echo "$image made in $((SECONDS - t0)) s"
}

ensure_base() { # image
  local image="$1"
  if [ "${EMS_REBUILD_BASES:-0}" = 1 ] && podman image exists "localhost/$image"; then
    podman rmi -f "localhost/$image" >/dev/null
  fi
  if have_or_pull "$image"; then
    return 0
  fi
  case "$image" in
    rust:*) make_rust_base "$image" ;;
    debian:*) make_debian_base "$image" ;;
    *)
      echo "cannot pull $image and do not know how to make it locally" >&2
      exit 1
      ;;
  esac
}

t_all=$SECONDS
build() { # dockerfile image
  local t0=$SECONDS old log
  log="$WORK/build-${2%%:*}.log"
  old="$(podman image inspect --format '{{.Id}}' "$2" 2>/dev/null || true)"
  echo "building $2 from $1"
  "${BUILD[@]}" -f "$1" -t "$2" . >"$log" 2>&1 || {
    tail -n 60 "$log" >&2
    echo "building $2 from $1 failed (log above)" >&2
    return 1
  }
  echo "$2 built in $((SECONDS - t0)) s: $(podman image inspect --format '{{.Size}}' "$2" | awk '{printf "%.1f MB", $1 / 1e6}')"
  # The image this tag named before, now superseded (kept if something still uses it).
  if [ -n "$old" ] && [ "$old" != "$(podman image inspect --format '{{.Id}}' "$2")" ]; then
    podman rmi "$old" >/dev/null 2>&1 || true
  fi
}

# ems-postgres needs only the Debian base and is mostly downloading packages: it is built
# beside the Rust base and the cargo build, which need the CPU.
pg_base="$(awk '/^FROM /{print $2; exit}' deploy/container/Containerfile.postgres)"
ensure_base "$pg_base"
build deploy/container/Containerfile.postgres "ems-postgres:$TAG" &
postgres_build=$!
trap 'pkill -TERM -P "$postgres_build" 2>/dev/null || true; rm -rf "$WORK"' EXIT

BASES=()
for f in deploy/Dockerfile.cloud deploy/Dockerfile.bus deploy/container/Containerfile.postgres; do
  while read -r image; do
    [ "$image" = scratch ] && continue
    [ "$image" = build ] && continue                # the Dockerfiles' own stage
    [ "$image" = "$pg_base" ] && continue           # ensured above
    [[ " ${BASES[*]-} " == *" $image "* ]] || BASES+=("$image")
  done < <(grep -E '^FROM ' "$f" | awk '{print $2}')
done
for image in "${BASES[@]}"; do
  ensure_base "$image"
done

# Dockerfile.cloud and Dockerfile.bus share their build stage line for line: the first build
# compiles both binaries, the second takes the stage from the layer cache.
build deploy/Dockerfile.cloud "ems-cloud:$TAG"
build deploy/Dockerfile.bus "ems-bus:$TAG"
wait "$postgres_build" || exit 1
# The stage images (1 GB each: sources and compilers) are only a cache within this run; the
# cargo caches that make the next build fast are the cache mounts, kept by podman apart.
podman image prune -f --filter label=io.ems.stage >/dev/null || true
# The names deploy/compose.yaml and deploy/k8s use, for podman-compose and `podman kube play`.
podman tag "ems-cloud:$TAG" localhost/ems-cloud:latest
podman tag "ems-bus:$TAG" localhost/ems-bus:latest
echo "images built in $((SECONDS - t_all)) s"
podman images --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E "/ems-(cloud|bus|postgres):$TAG " || true
