#!/usr/bin/env bash
# The local cluster under a fleet, with a replica killed: run by .ci/run (as root on a clean
# clone; installs haproxy and postgresql with apt-get when missing), or by hand.
#
# deploy/local/cluster.sh brings up PostgreSQL, 3 ems-cloud replicas and HAProxy on loopback
# (a state directory of its own, free ports), with 12 synthetic routes besides `synthetic-1`.
# A small fleet (`ems-bus fleet`, 3 buses per route) drives through the balancer; a third of
# the way in, one replica is killed with SIGKILL, and `cluster.sh up` starts it again. Checks:
#   - before the kill every replica served plans (consistent hashing spread the routes);
#   - after its restart the killed replica serves plans again (it takes its routes back);
#   - the fleet had no 4xx/5xx, at most one failed poll per bus, SOC_sc of every bus within
#     [0.50, 1.0];
#   - a route written through one replica is readable through every other (shared store).
# Everything the script started is stopped at the end, whatever the outcome (trap EXIT).
# Binaries: $EMS_CLOUD_BIN and $EMS_BUS_BIN (default target/release/…, built when missing).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"

CLUSTER="$ROOT/deploy/local/cluster.sh"
export EMS_CLUSTER_DIR
EMS_CLUSTER_DIR="$(mktemp -d /tmp/ems-cluster-test-XXXXXX)"
export EMS_CLOUD_BIN="${EMS_CLOUD_BIN:-$ROOT/target/release/ems-cloud}"
BUS_BIN="${EMS_BUS_BIN:-$ROOT/target/release/ems-bus}"
REPLICAS=3
BUSES="${EMS_CLUSTER_TEST_BUSES:-39}"
TIME_SCALE=20
DURATION_S=900  # simulated: 45 s of wall time at 20x
KILL_AFTER_S=15 # wall seconds into the fleet run
KILLED=2

fail() {
  echo "cluster test FAILED: $*" >&2
  exit 1
}

cleanup() {
  local rc=$?
  if [ -n "${FLEET_PID:-}" ] && kill -0 "$FLEET_PID" 2>/dev/null; then
    kill -KILL "$FLEET_PID" 2>/dev/null || true
  fi
  if [ "$rc" != 0 ]; then
    echo "--- cluster logs (last lines) ---" >&2
    for f in "$EMS_CLUSTER_DIR"/*.log "$EMS_CLUSTER_DIR"/fleet.json; do
      [ -f "$f" ] && { echo "== $f" >&2; tail -n 20 "$f" >&2; }
    done
  fi
  "$CLUSTER" down >/dev/null 2>&1 || true
  rm -rf "$EMS_CLUSTER_DIR"
  exit "$rc"
}
trap cleanup EXIT

if [ ! -x "$EMS_CLOUD_BIN" ] || [ ! -x "$BUS_BIN" ]; then
  echo "building ems-cloud and ems-bus (release)"
  cargo build --release --locked -p ems-cloud -p ems-bus
fi

# A balancer port with the replicas' ports after it free.
PORT="$(python3 - "$REPLICAS" <<'EOF'
import random, socket, sys
n = int(sys.argv[1])
for _ in range(200):
    p = random.randint(20000, 60000 - n - 1)
    socks = []
    try:
        for q in range(p, p + n + 1):
            s = socket.socket()
            s.bind(("127.0.0.1", q))
            socks.append(s)
        print(p)
        break
    except OSError:
        pass
    finally:
        for s in socks:
            s.close()
else:
    sys.exit("no free port range")
EOF
)"

t0=$SECONDS
"$CLUSTER" up --replicas "$REPLICAS" --port "$PORT" --routes 12
echo "cluster up in $((SECONDS - t0)) s"
"$CLUSTER" status

status_json() { "$CLUSTER" status --json; }
plans_of() { # replica number → plans it answered (from its /metrics)
  status_json | python3 -c "import json,sys; r=[x for x in json.load(sys.stdin)['replicas'] if x['replica']==$1][0]; print(r.get('plans', 0))"
}

# The fleet, through the balancer.
"$BUS_BIN" fleet --server "http://127.0.0.1:$PORT" --buses "$BUSES" --time-scale "$TIME_SCALE" \
  --duration "$DURATION_S" --token-file "$EMS_CLUSTER_DIR/tokens/fleet.token" --json \
  >"$EMS_CLUSTER_DIR/fleet.json" 2>"$EMS_CLUSTER_DIR/fleet.log" &
FLEET_PID=$!

sleep "$KILL_AFTER_S"
kill -0 "$FLEET_PID" 2>/dev/null || fail "the fleet ended before the kill"
status_json >"$EMS_CLUSTER_DIR/before-kill.json"
python3 - "$EMS_CLUSTER_DIR/before-kill.json" <<'EOF' || fail "not every replica served plans before the kill"
import json, sys
s = json.load(open(sys.argv[1]))
for r in s["replicas"]:
    print(f"before the kill: replica {r['replica']}: {r.get('plans', 0)} plans, {r.get('dp_solves', 0)} DP solves")
    assert r.get("plans", 0) > 0, r
EOF

victim="$(cat "$EMS_CLUSTER_DIR/replica-$KILLED.pid")"
echo "SIGKILL replica $KILLED (pid $victim)"
kill -KILL "$victim"
sleep 3
t1=$SECONDS
"$CLUSTER" up >/dev/null
echo "replica $KILLED restarted and ready in $((SECONDS - t1)) s"

wait "$FLEET_PID" || fail "the fleet exited with an error (see fleet.log)"
FLEET_PID=""
echo "plans of the restarted replica $KILLED during the rest of the fleet run: $(plans_of "$KILLED")"
# Should the restart have taken most of the run on a loaded machine: one plan per route
# through the balancer, so that the restarted replica's share of the routes reaches it.
FLEET="$(cat "$EMS_CLUSTER_DIR/tokens/fleet.token")"
for route in synthetic-1 $(seq -f 'city-%02g' 1 12); do
  code="$(curl -s -o /dev/null -w '%{http_code}' --max-time 30 -X POST \
    -H "authorization: Bearer $FLEET" -H 'content-type: application/json' \
    -d '{"bus_id":"probe","trip_start":"2014-11-03T08:00:00+08:00","position_s":0,"soc_bat":0.6,"soc_sc":0.8,"soh":1.0}' \
    "http://127.0.0.1:$PORT/v1/routes/$route/plan")"
  [ "$code" = 200 ] || fail "a plan of $route through the balancer answered $code"
done
status_json >"$EMS_CLUSTER_DIR/after.json"
"$CLUSTER" status

python3 - "$EMS_CLUSTER_DIR/fleet.json" "$EMS_CLUSTER_DIR/after.json" "$KILLED" <<'EOF' || fail "the fleet's report or the cluster's metrics are not as required"
import json, sys
fleet = json.load(open(sys.argv[1]))
after = json.load(open(sys.argv[2]))
killed = int(sys.argv[3])
e = fleet["errors"]
print(f"fleet: {fleet['buses']} buses, {fleet['plans']} plans, p50/p99 {fleet['latency_ms']['p50']:.1f}/"
      f"{fleet['latency_ms']['p99']:.1f} ms, errors {e}, failed polls {fleet['polls_failed']} "
      f"({fleet['buses_with_failed_polls']} buses, at most {fleet['polls_failed_max_per_bus']} per bus), "
      f"SOC_sc {fleet['soc_sc_min']:.3f}..{fleet['soc_sc_max']:.3f}")
ok = True
def check(cond, what):
    global ok
    if not cond:
        ok = False
        print("FAILED:", what)
check(e["http_4xx"] == 0 and e["http_5xx"] == 0, "no 4xx or 5xx answers")
check(fleet["polls_failed_max_per_bus"] <= 1, "at most one failed poll per bus")
check(0.50 <= fleet["soc_sc_min"] and fleet["soc_sc_max"] <= 1.0, "SOC_sc within [0.50, 1.0] for every bus")
check(fleet["plans"] > 0, "plans were answered")
r = [x for x in after["replicas"] if x["replica"] == killed][0]
print(f"after the restart: replica {killed}: {r.get('plans', 0)} plans, {r.get('dp_solves', 0)} DP solves")
check(r.get("plans", 0) > 0, "the restarted replica serves plans again (takes its routes back)")
sys.exit(0 if ok else 1)
EOF

# A route written through one replica is served by every replica (the shared store).
ADMIN="$(cat "$EMS_CLUSTER_DIR/tokens/admin.token")"
VIEWER="$(cat "$EMS_CLUSTER_DIR/tokens/viewer.token")"
python3 -c 'import json; print(json.dumps({"speed_mps": [0, 2, 4, 6, 8, 8, 8, 6, 4, 2, 0] * 12}))' \
  >"$EMS_CLUSTER_DIR/shared-check.json"
version="$(curl -sf --max-time 30 -X PUT -H "authorization: Bearer $ADMIN" -H 'content-type: application/json' \
  --data-binary @"$EMS_CLUSTER_DIR/shared-check.json" "http://127.0.0.1:$((PORT + 1))/v1/routes/shared-check" \
  | python3 -c 'import json,sys; print(json.load(sys.stdin)["version"])')" || fail "PUT through replica 1"
for ((i = 2; i <= REPLICAS; i++)); do
  t2=$SECONDS
  until [ "$(curl -s -o /dev/null -w '%{http_code}' --max-time 5 -H "authorization: Bearer $VIEWER" \
    "http://127.0.0.1:$((PORT + i))/v1/routes/shared-check")" = 200 ]; do
    [ $((SECONDS - t2)) -lt 60 ] || fail "replica $i does not serve the route written through replica 1 after 60 s"
    sleep 1
  done
  echo "route shared-check (version $version) written through replica 1 is served by replica $i"
done

echo "cluster test passed in $((SECONDS - t0)) s"
