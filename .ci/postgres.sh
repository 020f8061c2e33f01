# Sourced by .ci/run: a scratch PostgreSQL server for the store tests.
#
# pg_scratch_start: installs the Debian package when no server binaries are found, creates a
# throwaway cluster in a temporary directory owned by the `postgres` user (the server refuses
# to run as root), starts it on a free loopback port with trust authentication (nothing but
# this machine can reach it), creates the database `ems_test` and exports
# EMS_TEST_DATABASE_URL. pg_scratch_stop stops the server and removes the directory; .ci/run
# calls it from an EXIT trap, so it runs whatever the outcome.

PG_SCRATCH_DIR=""
PG_SCRATCH_BIN=""

pg_scratch_bin() {
  ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1
}

pg_scratch_start() {
  PG_SCRATCH_BIN="$(pg_scratch_bin)"
  if [ -z "$PG_SCRATCH_BIN" ] || [ ! -x "$PG_SCRATCH_BIN/postgres" ]; then
    echo "PostgreSQL server not found: installing the Debian package"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
    PG_SCRATCH_BIN="$(pg_scratch_bin)"
  fi
  local port
  port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()')"
  PG_SCRATCH_DIR="$(mktemp -d /tmp/ems-pg-XXXXXX)"
  chown postgres "$PG_SCRATCH_DIR"
  local as_pg=(runuser -u postgres --)
  "${as_pg[@]}" "$PG_SCRATCH_BIN/initdb" -D "$PG_SCRATCH_DIR/data" -U postgres -A trust \
    --no-sync >"$PG_SCRATCH_DIR/initdb.log" 2>&1 \
    || { cat "$PG_SCRATCH_DIR/initdb.log" >&2; return 1; }
  "${as_pg[@]}" "$PG_SCRATCH_BIN/pg_ctl" -D "$PG_SCRATCH_DIR/data" -l "$PG_SCRATCH_DIR/server.log" \
    -o "-p $port -k $PG_SCRATCH_DIR -c listen_addresses=127.0.0.1 -c max_connections=200" \
    -w -t 60 start >/dev/null \
    || { cat "$PG_SCRATCH_DIR/server.log" >&2; return 1; }
  "${as_pg[@]}" "$PG_SCRATCH_BIN/createdb" -h 127.0.0.1 -p "$port" -U postgres ems_test
  export EMS_TEST_DATABASE_URL="postgres://postgres@127.0.0.1:$port/ems_test"
  echo "scratch PostgreSQL $("$PG_SCRATCH_BIN/postgres" --version | awk '{print $3}') on 127.0.0.1:$port"
}

pg_scratch_stop() {
  if [ -n "$PG_SCRATCH_DIR" ] && [ -d "$PG_SCRATCH_DIR/data" ]; then
    runuser -u postgres -- "$PG_SCRATCH_BIN/pg_ctl" -D "$PG_SCRATCH_DIR/data" -m immediate \
      -w -t 30 stop >/dev/null 2>&1 || true
  fi
  if [ -n "$PG_SCRATCH_DIR" ]; then
    rm -rf "$PG_SCRATCH_DIR"
  fi
  PG_SCRATCH_DIR=""
}
