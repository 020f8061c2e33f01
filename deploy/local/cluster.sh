#!/usr/bin/env bash
# A local multi-replica ems-cloud behind HAProxy, with real parts, everything on 127.0.0.1:
#
#   deploy/local/cluster.sh up [--replicas N] [--port P] [--routes R] [--routes-dir DIR]
#                              [--balance uri|roundrobin]
#   deploy/local/cluster.sh status [--json]
#   deploy/local/cluster.sh down
#
# `up` starts (or, run again, completes — it is idempotent) a scratch PostgreSQL server (the
# Debian package), N `ems-cloud` replicas sharing it (ports P+1 … P+N), and HAProxy on port P
# (the Debian package; deploy/local/haproxy.cfg.in), uploads R synthetic routes (`city-01` …,
# besides the built-in `synthetic-1`) through the balancer — or, with `--routes-dir DIR`, the
# real cycles `DIR/NAME.csv` as routes `NAME` (every replica reads DIR at start; `--routes`
# then defaults to 0) — and returns once every replica
# lists every route and the balancer answers /readyz. A replica that died is started again by
# the next `up`. Missing packages are installed with apt-get (as root). Defaults: 3 replicas,
# port 8080, 12 synthetic routes, `--balance uri` (consistent hashing on the path).
#
# `status` prints each replica's plans and DP solves (from its /metrics) and HAProxy's view of
# it; `--json` prints the same as one JSON object. `down` stops everything `up` started
# (HAProxy, the replicas, PostgreSQL) and deletes the scratch database; the logs stay.
#
# State (pid files, logs, tokens, the rendered HAProxy config, the database) lives in
# ${EMS_CLUSTER_DIR:-/tmp/ems-cluster}. The cloud binary is ${EMS_CLOUD_BIN:-target/release/ems-cloud}
# (built with cargo when missing); ${EMS_CLUSTER_CLOUD_ARGS} is added to every replica's flags.
# Tokens of each role are made at the first `up`: $EMS_CLUSTER_DIR/tokens/{fleet,viewer,admin}.token.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
DIR="${EMS_CLUSTER_DIR:-/tmp/ems-cluster}"
CLOUD_BIN="${EMS_CLOUD_BIN:-$ROOT/target/release/ems-cloud}"
TEMPLATE="$ROOT/deploy/local/haproxy.cfg.in"
# Bounded waits, s: generous, for a loaded 2-core machine.
READY_WAIT_S="${EMS_CLUSTER_READY_WAIT_S:-300}"
STOP_WAIT_S=20

die() {
  echo "cluster.sh: $*" >&2
  exit 1
}
log() { echo "cluster.sh: $*" >&2; }

usage() {
  sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

# ---------------------------------------------------------------- helpers

as_pg() {
  if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

pg_bin() {
  ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1
}

ensure_packages() {
  local missing=()
  command -v haproxy >/dev/null 2>&1 || missing+=(haproxy)
  local bin
  bin="$(pg_bin)"
  { [ -n "$bin" ] && [ -x "$bin/postgres" ]; } || missing+=(postgresql)
  command -v python3 >/dev/null 2>&1 || missing+=(python3)
  command -v curl >/dev/null 2>&1 || missing+=(curl)
  if [ "${#missing[@]}" -gt 0 ]; then
    [ "$(id -u)" = 0 ] || die "missing ${missing[*]}: install them (apt-get install ${missing[*]}) or run as root"
    log "installing the Debian packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
}

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()'
}

port_free() {
  python3 - "$1" <<'EOF'
import socket, sys
s = socket.socket()
s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
try:
    s.bind(("127.0.0.1", int(sys.argv[1])))
except OSError:
    sys.exit(1)
EOF
}

# Whether the process of pid file $1 runs and is $2 (a name in its command line).
alive() {
  local pid
  [ -f "$1" ] || return 1
  pid="$(cat "$1" 2>/dev/null)" || return 1
  [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null && tr '\0' ' ' <"/proc/$pid/cmdline" 2>/dev/null | grep -q -- "$2"
}

# Stops the process of pid file $1 (named $2): SIGTERM, then SIGKILL after STOP_WAIT_S.
stop_pidfile() {
  local file="$1" name="$2" pid i
  if alive "$file" "$name"; then
    pid="$(cat "$file")"
    kill -TERM "$pid" 2>/dev/null || true
    for ((i = 0; i < STOP_WAIT_S * 10; i++)); do
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
      log "$name (pid $pid) did not stop in ${STOP_WAIT_S} s: SIGKILL"
      kill -KILL "$pid" 2>/dev/null || true
    fi
  fi
  rm -f "$file"
}

# HTTP status of GET $1 (000 when nothing answers).
http_status() {
  curl -s -o /dev/null -w '%{http_code}' --max-time 5 "$1" 2>/dev/null || true
}

# Waits until GET $1 answers 200, at most $2 s; $3 names it; $4 (optional) a pid file whose
# process must stay alive meanwhile.
wait_200() {
  local url="$1" limit="$2" what="$3" pidfile="${4:-}" t0=$SECONDS
  while [ "$(http_status "$url")" != 200 ]; do
    if [ -n "$pidfile" ] && ! alive "$pidfile" "$DIR/tokens/fleet.token"; then
      die "$what exited while starting (log: ${pidfile%.pid}.log)"
    fi
    [ $((SECONDS - t0)) -lt "$limit" ] || die "$what did not answer 200 at $url within $limit s"
    sleep 0.5
  done
}

load_state() {
  # shellcheck disable=SC1091
  [ -f "$DIR/cluster.env" ] && source "$DIR/cluster.env"
  return 0
}

replica_port() { echo $((PORT + $1)); }

# ---------------------------------------------------------------- PostgreSQL

pg_start() {
  local bin
  bin="$(pg_bin)"
  mkdir -p "$DIR/pg"
  if [ "$(id -u)" = 0 ]; then
    # The server runs as `postgres`, which must reach its directory inside ours.
    chmod o+x "$DIR"
    chown postgres "$DIR/pg"
  fi
  if [ ! -f "$DIR/pg/data/PG_VERSION" ]; then
    as_pg "$bin/initdb" -D "$DIR/pg/data" -U postgres -A trust --no-sync >"$DIR/pg/initdb.log" 2>&1 \
      || { cat "$DIR/pg/initdb.log" >&2; die "initdb failed"; }
  fi
  if as_pg "$bin/pg_ctl" -D "$DIR/pg/data" status >/dev/null 2>&1; then
    return 0
  fi
  as_pg "$bin/pg_ctl" -D "$DIR/pg/data" -l "$DIR/pg/server.log" \
    -o "-p $PG_PORT -k $DIR/pg -c listen_addresses=127.0.0.1 -c max_connections=300 -c fsync=off" \
    -w -t 60 start >/dev/null \
    || { cat "$DIR/pg/server.log" >&2; die "PostgreSQL did not start"; }
  as_pg "$bin/psql" -h 127.0.0.1 -p "$PG_PORT" -U postgres -tAc "SELECT 1 FROM pg_database WHERE datname = 'ems'" \
    | grep -q 1 || as_pg "$bin/createdb" -h 127.0.0.1 -p "$PG_PORT" -U postgres ems
  log "PostgreSQL $("$bin/postgres" --version | awk '{print $3}') on 127.0.0.1:$PG_PORT"
}

pg_stop() {
  local bin
  bin="$(pg_bin)"
  if [ -n "$bin" ] && [ -f "$DIR/pg/data/PG_VERSION" ]; then
    as_pg "$bin/pg_ctl" -D "$DIR/pg/data" -m fast -w -t "$STOP_WAIT_S" stop >/dev/null 2>&1 \
      || as_pg "$bin/pg_ctl" -D "$DIR/pg/data" -m immediate -w -t "$STOP_WAIT_S" stop >/dev/null 2>&1 || true
  fi
  rm -rf "$DIR/pg"
}

# ---------------------------------------------------------------- replicas

ensure_binary() {
  if [ ! -x "$CLOUD_BIN" ]; then
    [ -z "${EMS_CLOUD_BIN:-}" ] || die "EMS_CLOUD_BIN=$CLOUD_BIN is not an executable"
    log "building ems-cloud (release)"
    (cd "$ROOT" && cargo build --release -p ems-cloud) >&2
  fi
}

make_tokens() {
  mkdir -p "$DIR/tokens"
  chmod 700 "$DIR/tokens"
  local role
  for role in fleet viewer admin; do
    [ -s "$DIR/tokens/$role.token" ] \
      || python3 -c 'import secrets; print(secrets.token_hex(32))' >"$DIR/tokens/$role.token"
    chmod 600 "$DIR/tokens/$role.token"
  done
}

replica_start() {
  local i="$1" port
  port="$(replica_port "$i")"
  local pidfile="$DIR/replica-$i.pid"
  if alive "$pidfile" "$DIR/tokens/fleet.token"; then
    return 0
  fi
  port_free "$port" || die "port $port (replica $i) is taken by another process"
  # shellcheck disable=SC2086 # EMS_CLUSTER_CLOUD_ARGS is a list of flags
  (cd "$DIR" && exec "$CLOUD_BIN" --bind "127.0.0.1:$port" \
    --database-url "postgres://postgres@127.0.0.1:$PG_PORT/ems" \
    --fleet-token-file "$DIR/tokens/fleet.token" \
    --viewer-token-file "$DIR/tokens/viewer.token" \
    --admin-token-file "$DIR/tokens/admin.token" \
    ${ROUTES_DIR:+--routes-dir "$ROUTES_DIR"} \
    ${EMS_CLUSTER_CLOUD_ARGS:-} >>"$DIR/replica-$i.log" 2>&1) &
  echo $! >"$pidfile"
  log "replica $i: ems-cloud pid $(cat "$pidfile") on 127.0.0.1:$port"
}

# ---------------------------------------------------------------- routes

# R synthetic stop-and-go routes (like the built-in one: 1314 s, a stop every ~90 s, at most
# 60 km/h), seeded by their number, uploaded as JSON through the balancer. An unchanged
# profile keeps its version, so a second `up` changes nothing.
upload_routes() {
  python3 - "$ROUTES" "http://127.0.0.1:$PORT" "$DIR/tokens/admin.token" <<'EOF'
import json, random, sys, urllib.request

count, base, token_file = int(sys.argv[1]), sys.argv[2], sys.argv[3]
token = open(token_file).read().strip()

def route(seed, steps=1314):
    r = random.Random(seed)
    v = []
    while len(v) < steps + 1:
        v += [0.0] * int(r.uniform(15, 35))
        cruise = min(r.uniform(6, 14), 16.67)
        acc, dec = r.uniform(0.5, 0.9), r.uniform(0.6, 1.0)
        s = 0.0
        while s < cruise:
            s = min(cruise, s + acc)
            v.append(round(s, 3))
        v += [round(cruise, 3)] * int(r.uniform(15, 45))
        while s > 0:
            s = max(0.0, s - dec)
            v.append(round(s, 3))
    v = v[: steps + 1]
    v[-1] = 0.0
    return v

versions = {}
for n in range(1, count + 1):
    rid = f"city-{n:02d}"
    body = json.dumps({"speed_mps": route(1000 + n)}).encode()
    req = urllib.request.Request(
        f"{base}/v1/routes/{rid}", data=body, method="PUT",
        headers={"content-type": "application/json", "authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=30) as resp:
        versions[rid] = json.load(resp).get("version")
if versions:
    print(f"cluster.sh: routes {', '.join(f'{k} v{v}' for k, v in versions.items())}", file=sys.stderr)
EOF
}

# The CSV files of --routes-dir, one a line.
route_files() {
  [ -z "${ROUTES_DIR:-}" ] || find -L "$ROUTES_DIR" -maxdepth 1 -name '*.csv' -type f
}

# Waits until every replica lists every route (they pick up the others' writes within 10 s).
wait_routes() {
  local want=$((ROUTES + 1 + $(route_files | wc -l))) i t0=$SECONDS n
  for ((i = 1; i <= REPLICAS; i++)); do
    while true; do
      n="$(curl -s --max-time 5 -H "authorization: Bearer $(cat "$DIR/tokens/viewer.token")" \
        "http://127.0.0.1:$(replica_port "$i")/v1/routes" \
        | python3 -c 'import json,sys
try: print(len(json.load(sys.stdin)["routes"]))
except Exception: print(0)' 2>/dev/null || echo 0)"
      [ "$n" -ge "$want" ] && break
      [ $((SECONDS - t0)) -lt "$READY_WAIT_S" ] || die "replica $i lists $n of $want routes after $READY_WAIT_S s"
      sleep 1
    done
  done
}

# ---------------------------------------------------------------- HAProxy

render_haproxy() {
  local servers="" i
  for ((i = 1; i <= REPLICAS; i++)); do
    servers+="    server r$i 127.0.0.1:$(replica_port "$i")"$'\n'
  done
  python3 - "$TEMPLATE" "$DIR/haproxy.cfg" "$DIR" "$PORT" "$BALANCE" "$servers" <<'EOF'
import sys
template, out, state_dir, port, balance, servers = sys.argv[1:7]
text = open(template).read()
for key, value in (("@STATE_DIR@", state_dir), ("@PORT@", port), ("@BALANCE@", balance),
                   ("@SERVERS@", servers.rstrip("\n"))):
    text = text.replace(key, value)
open(out, "w").write(text)
EOF
  haproxy -c -q -f "$DIR/haproxy.cfg" || die "the rendered $DIR/haproxy.cfg is not valid"
}

haproxy_start() {
  render_haproxy
  if alive "$DIR/haproxy.pid" "$DIR/haproxy.cfg"; then
    return 0
  fi
  port_free "$PORT" || die "port $PORT (the balancer) is taken by another process"
  haproxy -f "$DIR/haproxy.cfg" -D -p "$DIR/haproxy.pid" >>"$DIR/haproxy.log" 2>&1 \
    || { cat "$DIR/haproxy.log" >&2; die "HAProxy did not start"; }
  log "HAProxy $(haproxy -v | awk 'NR==1 {print $3}') on 127.0.0.1:$PORT ($BALANCE), pid $(cat "$DIR/haproxy.pid")"
}

# ---------------------------------------------------------------- commands

cmd_up() {
  local replicas="" port="" routes="" balance="" routes_dir=""
  while [ $# -gt 0 ]; do
    case "$1" in
      --replicas) replicas="${2:?--replicas N}"; shift 2 ;;
      --port) port="${2:?--port P}"; shift 2 ;;
      --routes) routes="${2:?--routes R}"; shift 2 ;;
      --balance) balance="${2:?--balance uri|roundrobin}"; shift 2 ;;
      --routes-dir) routes_dir="${2:?--routes-dir DIR}"; shift 2 ;;
      -h | --help) usage ;;
      *) die "up: unknown option $1" ;;
    esac
  done
  for v in "$replicas" "$port" "$routes"; do
    [ -z "$v" ] || [[ "$v" =~ ^[0-9]+$ ]] || die "up: $v is not a whole number"
  done
  [ -z "$balance" ] || [ "$balance" = uri ] || [ "$balance" = roundrobin ] \
    || die "up: --balance is uri (consistent hashing on the path) or roundrobin, not $balance"
  mkdir -p "$DIR"
  if [ -n "$routes_dir" ]; then
    [ -d "$routes_dir" ] || die "up: --routes-dir $routes_dir is not a directory"
    routes_dir="$(cd "$routes_dir" && pwd)"
  fi
  REPLICAS="" PORT="" ROUTES="" BALANCE="" PG_PORT="" ROUTES_DIR=""
  load_state
  if [ -n "$REPLICAS" ]; then
    # A cluster was started here: `up` completes it, with the same settings.
    for pair in "replicas:$replicas:$REPLICAS" "port:$port:$PORT" "routes:$routes:$ROUTES" "balance:$balance:$BALANCE" "routes-dir:$routes_dir:$ROUTES_DIR"; do
      IFS=: read -r name given current <<<"$pair"
      [ -z "$given" ] || [ "$given" = "$current" ] \
        || die "a cluster with --$name $current is up in $DIR: run \`$0 down\` first"
    done
  else
    ROUTES_DIR="$routes_dir"
    local default_routes=12
    [ -z "$ROUTES_DIR" ] || default_routes=0
    REPLICAS="${replicas:-3}" PORT="${port:-8080}" ROUTES="${routes:-$default_routes}" BALANCE="${balance:-uri}"
    [ "$REPLICAS" -ge 1 ] && [ "$REPLICAS" -le 32 ] || die "up: --replicas must be in 1..32"
    [ "$PORT" -ge 1024 ] && [ $((PORT + REPLICAS)) -le 65535 ] || die "up: --port must leave room for the replicas' ports"
    ensure_packages
    PG_PORT="$(free_port)"
    cat >"$DIR/cluster.env" <<EOF
REPLICAS=$REPLICAS
PORT=$PORT
ROUTES=$ROUTES
BALANCE=$BALANCE
PG_PORT=$PG_PORT
ROUTES_DIR=$(printf '%q' "$ROUTES_DIR")
EOF
  fi
  ensure_packages
  ensure_binary
  make_tokens
  pg_start
  # The first replica alone first: it migrates the schema and trains (and stores) the PLF
  # model, which the others then load instead of training their own.
  replica_start 1
  wait_200 "http://127.0.0.1:$(replica_port 1)/readyz" "$READY_WAIT_S" "replica 1" "$DIR/replica-1.pid"
  local i
  for ((i = 2; i <= REPLICAS; i++)); do replica_start "$i"; done
  for ((i = 2; i <= REPLICAS; i++)); do
    wait_200 "http://127.0.0.1:$(replica_port "$i")/readyz" "$READY_WAIT_S" "replica $i" "$DIR/replica-$i.pid"
  done
  haproxy_start
  wait_200 "http://127.0.0.1:$PORT/readyz" "$READY_WAIT_S" "the balancer"
  upload_routes
  wait_routes
  echo "cluster up: http://127.0.0.1:$PORT ($REPLICAS replicas, $((ROUTES + 1 + $(route_files | wc -l))) routes, balance $BALANCE); tokens in $DIR/tokens"
}

cmd_down() {
  [ $# -eq 0 ] || die "down takes no options"
  REPLICAS="" PORT=""
  load_state
  stop_pidfile "$DIR/haproxy.pid" "$DIR/haproxy.cfg"
  local f
  for f in "$DIR"/replica-*.pid; do
    [ -e "$f" ] || continue
    stop_pidfile "$f" "$DIR/tokens/fleet.token"
  done
  pg_stop
  rm -f "$DIR/cluster.env" "$DIR/haproxy.sock"
  echo "cluster down (logs in $DIR)"
}

cmd_status() {
  local json=0
  [ "${1:-}" = --json ] && json=1
  REPLICAS="" PORT=""
  load_state
  if [ -z "$REPLICAS" ]; then
    [ "$json" = 1 ] && echo '{"up": false}' || echo "no cluster in $DIR"
    return 0
  fi
  local lines="" i pidfile running
  for ((i = 1; i <= REPLICAS; i++)); do
    pidfile="$DIR/replica-$i.pid"
    running=0
    alive "$pidfile" "$DIR/tokens/fleet.token" && running=1
    lines+="$i $(replica_port "$i") $running"$'\n'
  done
  local ha=0
  alive "$DIR/haproxy.pid" "$DIR/haproxy.cfg" && ha=1
  python3 - "$json" "$PORT" "$BALANCE" "$ha" "$DIR" "$lines" <<'EOF'
import json, os, socket, sys, urllib.request

as_json, port, balance, ha, state = sys.argv[1] == "1", sys.argv[2], sys.argv[3], sys.argv[4] == "1", sys.argv[5]
replica_lines = sys.argv[6]
token = open(os.path.join(state, "tokens", "viewer.token")).read().strip()

def metrics(p):
    req = urllib.request.Request(f"http://127.0.0.1:{p}/metrics",
                                 headers={"authorization": f"Bearer {token}"})
    out = {}
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            text = resp.read().decode()
    except Exception:
        return None
    plans_by_path = {}
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, _, value = line.rpartition(" ")
        try:
            value = float(value)
        except ValueError:
            continue
        if name == "ems_plan_latency_seconds_count":
            out["plans"] = int(value)
        elif name == "ems_dp_solves_total":
            out["dp_solves"] = int(value)
        elif name == "ems_table_cache_bytes":
            out["table_cache_bytes"] = int(value)
        elif name == "ems_table_cache_hits_total":
            out["cache_hits"] = int(value)
        elif name == "ems_table_cache_evictions_total":
            out["cache_evictions"] = int(value)
    return out

servers = {}
if ha:
    try:
        s = socket.socket(socket.AF_UNIX)
        s.settimeout(5)
        s.connect(os.path.join(state, "haproxy.sock"))
        s.sendall(b"show stat\n")
        data = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
        s.close()
        rows = data.decode().splitlines()
        head = rows[0].lstrip("# ").split(",")
        for row in rows[1:]:
            f = dict(zip(head, row.split(",")))
            if f.get("pxname") == "plan" and f.get("svname", "").startswith("r"):
                servers[f["svname"]] = {"state": f.get("status"), "requests": int(f.get("stot") or 0)}
    except Exception:
        pass

replicas = []
for line in replica_lines.splitlines():
    i, p, running = line.split()
    m = metrics(p) if running == "1" else None
    r = {"replica": int(i), "port": int(p), "running": running == "1"}
    if m is not None:
        r.update(m)
    hv = servers.get(f"r{i}")
    if hv:
        r["haproxy_state"] = hv["state"]
        r["haproxy_plan_requests"] = hv["requests"]
    replicas.append(r)

total = {k: sum(r.get(k, 0) for r in replicas) for k in ("plans", "dp_solves")}
if as_json:
    print(json.dumps({"up": True, "balancer": f"http://127.0.0.1:{port}", "balance": balance,
                      "haproxy_running": ha, "replicas": replicas, "total": total}))
else:
    print(f"balancer http://127.0.0.1:{port} ({balance}), HAProxy {'running' if ha else 'NOT running'}")
    print(f"{'replica':>7} {'port':>6} {'state':>8} {'haproxy':>8} {'plans':>9} {'dp_solves':>9} {'tables_MB':>9}")
    for r in replicas:
        state_ = "up" if r["running"] else "down"
        mb = r.get("table_cache_bytes")
        print(f"{r['replica']:>7} {r['port']:>6} {state_:>8} {r.get('haproxy_state', '-'):>8} "
              f"{r.get('plans', '-'):>9} {r.get('dp_solves', '-'):>9} "
              f"{(f'{mb / 1e6:.0f}' if mb is not None else '-'):>9}")
    print(f"{'total':>7} {'':>6} {'':>8} {'':>8} {total['plans']:>9} {total['dp_solves']:>9}")
EOF
}

case "${1:-}" in
  up) shift; cmd_up "$@" ;;
  down) shift; cmd_down "$@" ;;
  status) shift; cmd_status "$@" ;;
  *) usage ;;
esac
