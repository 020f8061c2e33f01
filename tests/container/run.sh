#!/usr/bin/env bash
# The images on a real container engine (podman): run by .ci/run after
# deploy/container/build.sh (as root on a clean clone), or by hand. Builds the images first
# when they are missing.
#
# 1. SQLite on a volume: ems-cloud:local (non-root, read-only root filesystem, /tmp a tmpfs,
#    the store on a named volume, configured by environment only) and a fleet from
#    ems-bus:local against it. Checks: both containers' own health checks pass; the process
#    runs as uid 10001; `podman stop` (SIGTERM) ends the cloud (with the fleet polling it)
#    and the fleet (mid-run) with exit 0 well within the grace period; a route written
#    before is served again after a restart of the container and by a new cloud container
#    on the same volume; a fleet run to its end has its plans answered without 4xx/5xx and
#    every trip report delivered.
# 2. PostgreSQL: ems-postgres:local (Debian's package on the same local base) on a volume,
#    the cloud on it and a second fleet run; the route written survives a cloud restart.
# 3. deploy/k8s on podman: `podman kube play` of the ConfigMap and Deployment (the Secret
#    becomes a podman secret; the Service's port is published on a free host port, podman
#    4.3 has no Service kind), checked by a plan through that port and the ConfigMap's route.
# 4. deploy/compose.yaml through podman-compose: the cloud and a fleet, the fleet's report.
# What podman cannot run (HPA, PDB, Ingress, the Job's semantics) is checked by the manifest
# test (tests/deploy) only.
#
# The engine flags are those that work on this kernel: runc (crun fails on its cgroup
# set-up), cgroupfs, explicit nofile/nproc ulimits. Everything the script starts (containers,
# pods, volumes, secrets, networks) carries its run's label or name and is removed on exit,
# pass or fail (trap EXIT).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"

TAG="${EMS_IMAGE_TAG:-local}"
CLOUD_IMAGE="localhost/ems-cloud:$TAG"
BUS_IMAGE="localhost/ems-bus:$TAG"
PG_IMAGE="localhost/ems-postgres:$TAG"
ID="ems-ct-$$-$RANDOM"
LABEL="ems-container-test=$ID"
# kube play makes this network on first use: removed at the end unless it was there before.
KUBE_NET_BEFORE="$(podman network ls --format '{{.Name}}' 2>/dev/null | grep -x podman-default-kube-network || true)"
WORK="$(mktemp -d /tmp/ems-container-test-XXXXXX)"
GRACE_S=30        # podman stop's SIGKILL deadline; the service drains for EMS_SHUTDOWN_GRACE_S
DRAIN_S=10
PODMAN=(podman --runtime runc --cgroup-manager cgroupfs)
RUN=("${PODMAN[@]}" run -d --label "$LABEL" --network host
  --ulimit nofile=4096:4096 --ulimit nproc=4096:4096)
# The same settings for what runs podman without these flags (the pods of `kube play` and
# their infra containers, podman-compose): a containers.conf of this run's own.
cat >"$WORK/containers.conf" <<'EOF'
[containers]
default_ulimits = ["nofile=4096:4096", "nproc=4096:4096"]
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
EOF
export CONTAINERS_CONF="$WORK/containers.conf"
KUBE_FILE="$WORK/kube.yaml"
COMPOSE_PROJECT="${ID//-/}"

compose() { # podman-compose on this run's copy of deploy/compose.yaml
  (cd "$WORK" && podman-compose -p "$COMPOSE_PROJECT" -f compose.yaml "$@")
}

fail() {
  echo "container test FAILED: $*" >&2
  exit 1
}

cleanup() {
  local rc=$?
  set +e
  if [ "$rc" != 0 ]; then
    echo "--- container logs (last lines) ---" >&2
    for c in $("${PODMAN[@]}" ps -a --filter "label=$LABEL" --format '{{.Names}}'); do
      echo "== $c" >&2
      "${PODMAN[@]}" logs --tail 20 "$c" >&2 2>&1
    done
  fi
  if [ -f "$KUBE_FILE" ]; then
    "${PODMAN[@]}" kube play --down "$KUBE_FILE" >/dev/null 2>&1
  fi
  if [ -f "$WORK/compose.yaml" ]; then
    compose down -v >/dev/null 2>&1
  fi
  # -v: with their anonymous volumes (the images' VOLUMEs).
  "${PODMAN[@]}" ps -a --filter "label=$LABEL" -q | xargs -r "${PODMAN[@]}" rm -f -v -t 0 >/dev/null 2>&1
  "${PODMAN[@]}" volume ls --filter "label=$LABEL" -q | xargs -r "${PODMAN[@]}" volume rm -f >/dev/null 2>&1
  # The ConfigMap's volume (kube play --down leaves it), compose's network, kube play's.
  "${PODMAN[@]}" volume rm -f "$ID-routes" >/dev/null 2>&1
  "${PODMAN[@]}" network rm -f "${COMPOSE_PROJECT}_default" >/dev/null 2>&1
  if [ -z "$KUBE_NET_BEFORE" ]; then
    "${PODMAN[@]}" network rm -f podman-default-kube-network >/dev/null 2>&1
  fi
  "${PODMAN[@]}" secret rm "$ID-secrets" >/dev/null 2>&1
  rm -rf "$WORK"
  exit "$rc"
}
trap cleanup EXIT

for tool in podman runc; do
  command -v "$tool" >/dev/null 2>&1 || NEED_BUILD=1
done
for image in "$CLOUD_IMAGE" "$BUS_IMAGE" "$PG_IMAGE"; do
  podman image exists "$image" 2>/dev/null || NEED_BUILD=1
done
if [ -n "${NEED_BUILD:-}" ]; then
  "$ROOT/deploy/container/build.sh"
fi
if ! command -v podman-compose >/dev/null 2>&1; then
  echo "installing podman-compose (Debian package)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman-compose >/dev/null
fi

# The manifests are edited with PyYAML: python3 if it has it, else Debian's (a dependency of
# podman-compose, installed above).
PY=python3
python3 -c 'import yaml' 2>/dev/null || PY=/usr/bin/python3

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()'
}
token() { python3 -c 'import secrets; print(secrets.token_hex(32))'; }
FLEET="$(token)"
ADMIN="$(token)"
VIEWER="$(token)"

# Waits until the container's own HEALTHCHECK passes (podman runs it on demand: there is no
# systemd timer here), at most $2 s.
wait_healthy() { # container timeout_s
  local t0=$SECONDS
  until "${PODMAN[@]}" healthcheck run "$1" >/dev/null 2>&1; do
    [ "$("${PODMAN[@]}" inspect --format '{{.State.Running}}' "$1")" = true ] \
      || fail "$1 exited before it was healthy"
    [ $((SECONDS - t0)) -lt "$2" ] || fail "$1 not healthy after $2 s"
    sleep 1
  done
  local status
  status="$("${PODMAN[@]}" inspect --format '{{.State.Health.Status}}' "$1" 2>/dev/null \
    || "${PODMAN[@]}" inspect --format '{{.State.Healthcheck.Status}}' "$1")"
  [ "$status" = healthy ] || fail "$1: health status $status after a passing check"
  echo "$1 healthy after $((SECONDS - t0)) s (its HEALTHCHECK)"
}

# SIGTERM through `podman stop`; the container must exit 0 before the SIGKILL deadline.
stop_cleanly() { # container what
  local t0=$SECONDS code
  "${PODMAN[@]}" stop -t "$GRACE_S" "$1" >/dev/null
  local took=$((SECONDS - t0))
  code="$("${PODMAN[@]}" inspect --format '{{.State.ExitCode}}' "$1")"
  [ "$code" = 0 ] || fail "$2 exited $code after SIGTERM (took $took s)"
  [ "$took" -lt "$GRACE_S" ] || fail "$2 needed $took s to stop (SIGKILL at $GRACE_S s)"
  echo "$2 stopped by SIGTERM: exit 0 in $took s (grace $GRACE_S s)"
}

# The cloud, configured by environment only: $1 container name, $2 port, $3 database URL,
# rest: more podman run options (volumes).
start_cloud() {
  local name="$1" port="$2" url="$3"
  shift 3
  "${RUN[@]}" --name "$name" --read-only --tmpfs /tmp "$@" \
    -e EMS_BIND="127.0.0.1:$port" -e EMS_DATABASE_URL="$url" \
    -e EMS_FLEET_TOKENS="$FLEET" -e EMS_ADMIN_TOKENS="$ADMIN" -e EMS_VIEWER_TOKENS="$VIEWER" \
    -e EMS_SHUTDOWN_GRACE_S="$DRAIN_S" -e EMS_LOG_FORMAT=json \
    "$CLOUD_IMAGE" >/dev/null
}

check_identity() { # container
  local pid uid ro
  pid="$("${PODMAN[@]}" inspect --format '{{.State.Pid}}' "$1")"
  uid="$(awk '/^Uid:/ {print $2}' "/proc/$pid/status")"
  [ "$uid" = 10001 ] || fail "$1 runs as uid $uid, not 10001"
  ro="$("${PODMAN[@]}" inspect --format '{{.HostConfig.ReadonlyRootfs}}' "$1")"
  [ "$ro" = true ] || fail "$1 does not have a read-only root filesystem"
  echo "$1: uid $uid, read-only root filesystem"
}

# A fleet from the bus image against the cloud on $2; waits $3 wall seconds, checks its
# health check, then stops it with SIGTERM (exit 0) — or lets it finish when $3 is 0.
run_fleet() { # name port duration_s
  local name="$1" port="$2" hport
  FLEET_SEED=$((FLEET_SEED + 1))
  hport="$(free_port)"
  "${RUN[@]}" --name "$name" --read-only \
    -e EMS_SERVER="http://127.0.0.1:$port" -e EMS_BUSES=6 -e EMS_TIME_SCALE=20 \
    -e EMS_DURATION_S="$3" -e EMS_HEALTH_BIND="127.0.0.1:$hport" -e EMS_TOKEN="$FLEET" \
    -e EMS_SEED="$FLEET_SEED" "$BUS_IMAGE" --json >/dev/null
  wait_healthy "$name" 60
}

fleet_report_ok() { # container
  "${PODMAN[@]}" logs "$1" 2>/dev/null | grep '^{' | tail -n 1 >"$WORK/$1.json"
  python3 - "$WORK/$1.json" <<'EOF' || fail "$1: the fleet's report is not as required"
import json, sys
f = json.load(open(sys.argv[1]))
e = f["errors"]
print(f"fleet: {f['buses']} buses, {f['plans']} plans, p50 {f['latency_ms']['p50']:.1f} ms, errors {e}")
assert f["plans"] > 0, "no plans answered"
assert e["http_4xx"] == 0 and e["http_5xx"] == 0, "4xx/5xx answers"
t = f["trip_reports"]
print(f"trip reports: {t}")
assert t["sent"] > 0 and t["failed"] == 0 and t["unsent"] == 0, "trip reports not all delivered"
EOF
}

put_route() { # port route
  python3 -c 'import json; print(json.dumps({"speed_mps": [0, 3, 6, 9, 9, 9, 6, 3, 0] * 20}))' >"$WORK/route.json"
  curl -sf --max-time 30 -X PUT -H "authorization: Bearer $ADMIN" -H 'content-type: application/json' \
    --data-binary @"$WORK/route.json" "http://127.0.0.1:$1/v1/routes/$2" \
    | python3 -c 'import json,sys; print(json.load(sys.stdin)["version"])'
}
# The route as PUT: the version written, the same speed samples.
route_is_served() { # port route version
  curl -sf --max-time 30 -H "authorization: Bearer $VIEWER" "http://127.0.0.1:$1/v1/routes/$2" \
    >"$WORK/route-got.json" || return 1
  python3 - "$WORK/route.json" "$WORK/route-got.json" "$3" <<'EOF'
import json, sys
put, got, version = json.load(open(sys.argv[1])), json.load(open(sys.argv[2])), int(sys.argv[3])
assert got["summary"]["version"] == version, got["summary"]
assert got["speed_mps"] == put["speed_mps"], "other speed samples"
EOF
}
plan_code() { # base_url route
  curl -s -o "$WORK/plan.json" -w '%{http_code}' --max-time 60 -X POST \
    -H "authorization: Bearer $FLEET" -H 'content-type: application/json' \
    -d '{"bus_id":"ct-probe","trip_start":"2014-11-03T08:00:00+08:00","position_s":0,"soc_bat":0.6,"soc_sc":0.8,"soh":1.0}' \
    "$1/v1/routes/$2/plan"
}

t_all=$SECONDS
# Each fleet run its own seed: a trip id reported again with other content is a 409 by design.
FLEET_SEED=100
for image in "$CLOUD_IMAGE" "$BUS_IMAGE"; do
  echo "$image: $(podman image inspect --format '{{.Size}}' "$image" | awk '{printf "%.1f MB", $1 / 1e6}')"
done

# --- 1. SQLite on a volume --------------------------------------------------------------
echo "== 1. ems-cloud (SQLite on a volume) and a fleet"
PORT="$(free_port)"
"${PODMAN[@]}" volume create --label "$LABEL" "$ID-state" >/dev/null
start_cloud "$ID-cloud" "$PORT" "sqlite:///var/lib/ems/ems.db" -v "$ID-state:/var/lib/ems"
wait_healthy "$ID-cloud" 180
check_identity "$ID-cloud"
version="$(put_route "$PORT" ct-durable)" || fail "PUT /v1/routes/ct-durable"
run_fleet "$ID-fleet" "$PORT" 3600
sleep 15
# SIGTERM to the cloud while the fleet polls it (it drains, then exits), then to the fleet.
stop_cleanly "$ID-cloud" "ems-cloud (SIGTERM with the fleet running)"
stop_cleanly "$ID-fleet" "the fleet (SIGTERM mid-run)"
# The same container started again, on its volume.
"${PODMAN[@]}" start "$ID-cloud" >/dev/null
wait_healthy "$ID-cloud" 180
route_is_served "$PORT" ct-durable "$version" \
  || fail "the restarted cloud container does not serve route ct-durable version $version"
echo "route ct-durable (version $version) survived the container's restart"
run_fleet "$ID-fleet2" "$PORT" 300
code="$("${PODMAN[@]}" wait "$ID-fleet2")"
[ "$code" = 0 ] || fail "the fleet that ran to its end exited $code"
fleet_report_ok "$ID-fleet2"
stop_cleanly "$ID-cloud" "ems-cloud (SQLite)"
"${PODMAN[@]}" rm -v "$ID-cloud" >/dev/null
start_cloud "$ID-cloud-b" "$PORT" "sqlite:///var/lib/ems/ems.db" -v "$ID-state:/var/lib/ems"
wait_healthy "$ID-cloud-b" 180
route_is_served "$PORT" ct-durable "$version" \
  || fail "a new cloud container on the same volume does not serve route ct-durable version $version"
echo "route ct-durable (version $version) survived the container's replacement (SQLite on the volume)"
stop_cleanly "$ID-cloud-b" "ems-cloud (SQLite, second container)"

# --- 2. PostgreSQL ----------------------------------------------------------------------
echo "== 2. ems-postgres, ems-cloud on it and a second fleet run"
PG_PASSWORD="$(token)"
"${PODMAN[@]}" volume create --label "$LABEL" "$ID-pgdata" >/dev/null
# On podman's bridge network (its own address, port 5432): the host-network cloud and the
# kube-played pod (part 3) both reach it there.
"${PODMAN[@]}" run -d --label "$LABEL" --network bridge \
  --ulimit nofile=4096:4096 --ulimit nproc=4096:4096 \
  --name "$ID-postgres" -e POSTGRES_PASSWORD="$PG_PASSWORD" \
  -v "$ID-pgdata:/var/lib/postgresql/data" "$PG_IMAGE" >/dev/null
t0=$SECONDS
until "${PODMAN[@]}" exec "$ID-postgres" pg_isready -q -h 127.0.0.1 -d ems 2>/dev/null; do
  [ "$("${PODMAN[@]}" inspect --format '{{.State.Running}}' "$ID-postgres")" = true ] \
    || fail "ems-postgres exited"
  [ $((SECONDS - t0)) -lt 120 ] || fail "ems-postgres not ready after 120 s"
  sleep 1
done
PG_IP="$("${PODMAN[@]}" inspect --format '{{.NetworkSettings.IPAddress}}' "$ID-postgres")"
[ -n "$PG_IP" ] || fail "ems-postgres has no address on the bridge network"
echo "ems-postgres ready on $PG_IP:5432 after $((SECONDS - t0)) s"
PG_URL="postgres://postgres:$PG_PASSWORD@$PG_IP:5432/ems"
PORT="$(free_port)"
start_cloud "$ID-cloud-pg" "$PORT" "$PG_URL"
wait_healthy "$ID-cloud-pg" 180
check_identity "$ID-cloud-pg"
version="$(put_route "$PORT" ct-shared)" || fail "PUT /v1/routes/ct-shared (PostgreSQL)"
run_fleet "$ID-fleet-pg" "$PORT" 300
code="$("${PODMAN[@]}" wait "$ID-fleet-pg")"
[ "$code" = 0 ] || fail "the fleet against the PostgreSQL-backed cloud exited $code"
fleet_report_ok "$ID-fleet-pg"
stop_cleanly "$ID-cloud-pg" "ems-cloud (PostgreSQL)"
"${PODMAN[@]}" rm -v "$ID-cloud-pg" >/dev/null
start_cloud "$ID-cloud-pg2" "$PORT" "$PG_URL"
wait_healthy "$ID-cloud-pg2" 180
route_is_served "$PORT" ct-shared "$version" \
  || fail "a new cloud container does not serve route ct-shared version $version from PostgreSQL"
echo "route ct-shared (version $version) served from PostgreSQL by a new cloud container"
stop_cleanly "$ID-cloud-pg2" "ems-cloud (PostgreSQL, second container)"

# --- 3. deploy/k8s through podman kube play ---------------------------------------------
echo "== 3. podman kube play: deploy/k8s ConfigMap + Deployment (+ Secret, Service port)"
KUBE_PORT="$(free_port)"
"$PY" - "$KUBE_FILE" "$KUBE_PORT" "$CLOUD_IMAGE" "$PG_URL" "$FLEET" "$ADMIN" "$VIEWER" "$ID" \
  "$WORK/secret.json" <<'EOF' || fail "preparing the kube manifests"
import base64, json, sys, yaml
out, port, image, url, fleet, admin, viewer, run_id, secret_out = sys.argv[1:]
docs = {}
for f in ["configmap-routes.yaml", "deployment.yaml", "service.yaml", "secret.yaml"]:
    for d in yaml.safe_load_all(open(f"deploy/k8s/{f}")):
        docs[d["kind"]] = d
dep, svc, sec = docs["Deployment"], docs["Service"], docs["Secret"]
# The Secret's keys with this run's values, as the podman secret secretKeyRef reads (podman
# 4.3: a JSON map of key to base64 value).
values = {"fleet-tokens": fleet, "admin-tokens": admin, "viewer-tokens": viewer,
          "fleet-token": fleet, "database-url": url}
assert set(values) == set(sec["stringData"]), f"the Secret's keys changed: {sorted(sec['stringData'])}"
json.dump({k: base64.b64encode(v.encode()).decode() for k, v in values.items()}, open(secret_out, "w"))
pod = dep["spec"]["template"]["spec"]
c = pod["containers"][0]
c["image"] = image
for e in c["env"]:
    ref = e.get("valueFrom", {}).get("secretKeyRef")
    if ref:
        ref["name"] = f"{run_id}-secrets"
# The Service (podman 4.3 has no Service kind): its port's target published on a host port.
svc_port = svc["spec"]["ports"][0]
target = svc_port["targetPort"]
matched = [p for p in c["ports"] if p.get("name") == target or p["containerPort"] == target]
assert matched, f"the Service's targetPort {target} names no container port"
matched[0]["hostPort"] = int(port)
matched[0]["hostIP"] = "127.0.0.1"
dep["metadata"]["name"] = f"{run_id}-kube"
# One replica: podman runs one pod per Deployment.
dep["spec"]["replicas"] = 1
# The ConfigMap under this run's name (podman keeps it as a volume of that name).
cm = docs["ConfigMap"]
vols = [v for v in pod["volumes"] if v.get("configMap", {}).get("name") == cm["metadata"]["name"]]
assert vols, "the Deployment does not mount the ConfigMap"
cm["metadata"]["name"] = f"{run_id}-routes"
for v in vols:
    v["configMap"]["name"] = cm["metadata"]["name"]
yaml.safe_dump_all([cm, dep], open(out, "w"))
EOF
"${PODMAN[@]}" secret create "$ID-secrets" "$WORK/secret.json" >/dev/null
"${PODMAN[@]}" kube play "$KUBE_FILE" >"$WORK/kube-play.log" 2>&1 \
  || { cat "$WORK/kube-play.log" >&2; fail "podman kube play"; }
t0=$SECONDS
until [ "$(curl -s -o /dev/null -w '%{http_code}' --max-time 5 "http://127.0.0.1:$KUBE_PORT/readyz")" = 200 ]; do
  [ $((SECONDS - t0)) -lt 180 ] || fail "the kube-played pod is not ready on 127.0.0.1:$KUBE_PORT after 180 s"
  sleep 1
done
echo "kube-played ems-cloud ready through the published port $KUBE_PORT after $((SECONDS - t0)) s"
code="$(plan_code "http://127.0.0.1:$KUBE_PORT" demo-loop)"
[ "$code" = 200 ] || fail "a plan of the ConfigMap's route demo-loop through the published port answered $code: $(cat "$WORK/plan.json")"
echo "plan of route demo-loop (from the ConfigMap) through the published port: 200"
KUBE_POD="$("${PODMAN[@]}" pod ps --filter "name=$ID-kube" --format '{{.Name}}' | head -n 1)"
KUBE_CTR="$("${PODMAN[@]}" ps --filter "pod=$KUBE_POD" --format '{{.Names}} {{.IsInfra}}' | awk '$2 == "false" {print $1}' | head -n 1)"
[ -n "$KUBE_CTR" ] || fail "no ems-cloud container in the kube-played pod $KUBE_POD"
check_identity "$KUBE_CTR"
"${PODMAN[@]}" kube play --down "$KUBE_FILE" >/dev/null
rm -f "$KUBE_FILE"

# --- 4. deploy/compose.yaml through podman-compose --------------------------------------
echo "== 4. podman-compose: deploy/compose.yaml"
COMPOSE_PORT="$(free_port)"
printf '%s\n' "$FLEET" >"$WORK/fleet_token"
printf '%s\n' "$ADMIN" >"$WORK/admin_token"
chmod 644 "$WORK/fleet_token" "$WORK/admin_token"
"$PY" - "$WORK" "$COMPOSE_PORT" "$CLOUD_IMAGE" "$BUS_IMAGE" "$LABEL" <<'EOF' || fail "preparing the compose file"
import sys, yaml
work, port, cloud_image, bus_image, label = sys.argv[1:]
doc = yaml.safe_load(open("deploy/compose.yaml"))
s = doc["services"]
# The images built here (compose would build them itself from the same Dockerfiles).
for name, image in (("ems-cloud", cloud_image), ("fleet", bus_image)):
    s[name].pop("build", None)
    s[name]["image"] = image
    s[name].setdefault("labels", {})[label.split("=")[0]] = label.split("=")[1]
s["ems-cloud"]["ports"] = [f"127.0.0.1:{port}:8080"]
s["fleet"]["environment"].update({"EMS_BUSES": "6", "EMS_TIME_SCALE": "20", "EMS_DURATION_S": "300",
                                  "EMS_SEED": "900"})
s["fleet"]["command"] = ["--json"]
# podman-compose 1.0.3 runs every compose healthcheck through /bin/sh, which the image does
# not have: the image's own HEALTHCHECK applies instead, and the compose one is run below
# with `podman exec`, as Docker would run it.
test = s["ems-cloud"].pop("healthcheck")["test"]
assert test[0] == "CMD", test
with open(f"{work}/compose-healthcheck", "w") as f:
    f.write("\n".join(test[1:]) + "\n")
# podman-compose 1.0.3 reads secrets from files only (not `environment:`): the same tokens,
# written to files.
for name, secret in doc["secrets"].items():
    assert "environment" in secret, f"secret {name}: expected `environment:`"
    doc["secrets"][name] = {"file": f"{work}/{name}"}
yaml.safe_dump(doc, open(f"{work}/compose.yaml", "w"))
EOF
# The cloud first: podman-compose does not wait for `condition: service_healthy`.
compose up -d ems-cloud >"$WORK/compose-up.log" 2>&1 \
  || { cat "$WORK/compose-up.log" >&2; fail "podman-compose up ems-cloud"; }
CLOUD_CTR="$("${PODMAN[@]}" ps -a --filter "label=$LABEL" --filter "label=com.docker.compose.service=ems-cloud" --format '{{.Names}}' | head -n 1)"
[ -n "$CLOUD_CTR" ] || fail "podman-compose started no ems-cloud container"
wait_healthy "$CLOUD_CTR" 180
mapfile -t COMPOSE_CHECK <"$WORK/compose-healthcheck"
"${PODMAN[@]}" exec "$CLOUD_CTR" "${COMPOSE_CHECK[@]}" \
  || fail "the compose file's healthcheck (${COMPOSE_CHECK[*]}) fails in the container"
echo "compose healthcheck (${COMPOSE_CHECK[*]}) passes"
code="$(curl -s -o /dev/null -w '%{http_code}' --max-time 10 "http://127.0.0.1:$COMPOSE_PORT/readyz")"
[ "$code" = 200 ] || fail "the compose cloud's published port answered /readyz with $code"
compose up -d fleet >>"$WORK/compose-up.log" 2>&1 \
  || { cat "$WORK/compose-up.log" >&2; fail "podman-compose up fleet"; }
FLEET_CTR="$("${PODMAN[@]}" ps -a --filter "label=$LABEL" --filter "label=com.docker.compose.service=fleet" --format '{{.Names}}' | head -n 1)"
[ -n "$FLEET_CTR" ] || fail "podman-compose started no fleet container"
code="$("${PODMAN[@]}" wait "$FLEET_CTR")"
[ "$code" = 0 ] || fail "the compose fleet exited $code"
fleet_report_ok "$FLEET_CTR"
stop_cleanly "$CLOUD_CTR" "the compose ems-cloud"
compose down -v >/dev/null 2>&1
rm -f "$WORK/compose.yaml"

echo "container test passed in $((SECONDS - t_all)) s"
