#!/usr/bin/env bash
# The affinity measurement of BENCHMARKS.md ("Several replicas"): the same fleet through HAProxy
# against a fresh local cluster (deploy/local/cluster.sh) in each of these modes:
#   uri         3 replicas, consistent hashing on the route's plan path (the default)
#   roundrobin  3 replicas, round robin (the baseline)
#   single      1 replica behind the same HAProxy
#   uri-kill    as uri, replica 2 killed with SIGKILL at half the run's wall time and restarted
# and prints one line per mode: the plan split over the replicas (from their /metrics), DP
# solves summed over them, table memory, and the fleet's plans, latency, errors, failed polls
# and SOC_sc range. Usage: deploy/local/bench.sh [MODE...] (default: all four).
# Environment: BUSES (2000), TIME_SCALE (10), DURATION_S (600), ROUTES (12), PORT (18180),
# OUT (a new directory under /tmp) for the JSON of each run; EMS_BUS_BIN (target/release/ems-bus);
# CACHE_MB (3072): each replica's table cache, large enough that no run evicts (a single
# replica, or round robin, holds every route's tables), so the solves compare the balancing only.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CLUSTER="$ROOT/deploy/local/cluster.sh"
BUS_BIN="${EMS_BUS_BIN:-$ROOT/target/release/ems-bus}"
BUSES="${BUSES:-2000}" TIME_SCALE="${TIME_SCALE:-10}" DURATION_S="${DURATION_S:-600}"
ROUTES="${ROUTES:-12}" PORT="${PORT:-18180}"
OUT="${OUT:-$(mktemp -d /tmp/ems-cluster-bench-XXXXXX)}"
mkdir -p "$OUT"
export EMS_CLUSTER_DIR="${EMS_CLUSTER_DIR:-/tmp/ems-cluster-bench}"
export EMS_CLUSTER_CLOUD_ARGS="--cache-mb ${CACHE_MB:-3072} ${EMS_CLUSTER_CLOUD_ARGS:-}"
FLEET_PID=""
cleanup() {
  [ -z "$FLEET_PID" ] || kill -KILL "$FLEET_PID" 2>/dev/null || true
  "$CLUSTER" down >/dev/null 2>&1 || true
}
trap cleanup EXIT
[ -x "$BUS_BIN" ] || (cd "$ROOT" && cargo build --release -p ems-bus)
modes=("$@")
[ "${#modes[@]}" -gt 0 ] || modes=(uri roundrobin single uri-kill)

for mode in "${modes[@]}"; do
  case "$mode" in
    uri | uri-kill) args=(--replicas 3 --balance uri) ;;
    roundrobin) args=(--replicas 3 --balance roundrobin) ;;
    single) args=(--replicas 1 --balance uri) ;;
    *) echo "unknown mode $mode" >&2; exit 2 ;;
  esac
  "$CLUSTER" down >/dev/null 2>&1 || true
  rm -f "$EMS_CLUSTER_DIR"/replica-*.log # this run's logs only
  "$CLUSTER" up --port "$PORT" --routes "$ROUTES" "${args[@]}" 2>"$OUT/$mode.up.log" >/dev/null
  echo "$(date -u +%H:%M:%S) $mode: cluster up, fleet of $BUSES buses (load $(cut -d' ' -f1-3 /proc/loadavg))" >&2
  "$BUS_BIN" fleet --server "http://127.0.0.1:$PORT" --buses "$BUSES" --time-scale "$TIME_SCALE" \
    --duration "$DURATION_S" --token-file "$EMS_CLUSTER_DIR/tokens/fleet.token" --json \
    >"$OUT/$mode.fleet.json" 2>"$OUT/$mode.fleet.log" &
  FLEET_PID=$!
  if [ "$mode" = uri-kill ]; then
    sleep "$(python3 -c "print($DURATION_S / $TIME_SCALE / 2)")"
    "$CLUSTER" status --json >"$OUT/$mode.before-kill.json"
    kill -KILL "$(cat "$EMS_CLUSTER_DIR/replica-2.pid")"
    echo "$(date -u +%H:%M:%S) $mode: replica 2 killed" >&2
    sleep 3
    "$CLUSTER" up >/dev/null 2>&1
    echo "$(date -u +%H:%M:%S) $mode: replica 2 restarted" >&2
  fi
  wait "$FLEET_PID"
  FLEET_PID=""
  "$CLUSTER" status --json >"$OUT/$mode.status.json"
  cp "$EMS_CLUSTER_DIR"/replica-*.log "$OUT/" 2>/dev/null || true
  for f in "$OUT"/replica-*.log; do mv "$f" "$OUT/$mode.$(basename "$f")"; done
  python3 - "$mode" "$OUT/$mode.fleet.json" "$OUT/$mode.status.json" "$OUT/$mode.before-kill.json" <<'PY'
import json, os, sys
mode, fleet, status, before = sys.argv[1], json.load(open(sys.argv[2])), json.load(open(sys.argv[3])), sys.argv[4]
reps = status["replicas"]
split = " / ".join(str(r.get("plans", 0)) for r in reps)
solves = sum(r.get("dp_solves", 0) for r in reps)
extra = ""
if os.path.exists(before):
    b = json.load(open(before))
    killed = [r for r in b["replicas"] if r["replica"] == 2][0]
    extra = f", replica 2 before its kill: {killed.get('plans', 0)} plans, {killed.get('dp_solves', 0)} solves"
    solves_all = solves + killed.get("dp_solves", 0)
    extra += f"; solves incl. the killed process: {solves_all}"
mb = " / ".join(f"{r.get('table_cache_bytes', 0) / 1e6:.0f}" for r in reps)
evictions = sum(r.get("cache_evictions", 0) for r in reps)
l, e = fleet["latency_ms"], fleet["errors"]
print(f"{mode}: plans per replica {split} (fleet {fleet['plans']}), DP solves {solves}, table MB {mb}, evictions {evictions}, "
      f"p50/p90/p99/max {l['p50']:.1f}/{l['p90']:.1f}/{l['p99']:.1f}/{l['max']:.0f} ms, errors {e}, "
      f"failed polls {fleet['polls_failed']} ({fleet['buses_with_failed_polls']} buses, max {fleet['polls_failed_max_per_bus']}/bus), "
      f"SOC_sc {fleet['soc_sc_min']:.3f}..{fleet['soc_sc_max']:.3f}{extra}")
PY
done
echo "JSON of each run in $OUT" >&2
