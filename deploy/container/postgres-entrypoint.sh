#!/bin/sh
# Entry point of ems-postgres (Containerfile.postgres): creates the cluster on first start,
# then runs the server in the foreground with the given arguments.
set -eu
: "${POSTGRES_PASSWORD:?POSTGRES_PASSWORD must be set (the superuser's password)}"
: "${PGDATA:=/var/lib/postgresql/data}"
: "${POSTGRES_DB:=ems}"
BIN="$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)"
if [ ! -s "$PGDATA/PG_VERSION" ]; then
  pwfile="$(mktemp)"
  printf '%s\n' "$POSTGRES_PASSWORD" >"$pwfile"
  "$BIN/initdb" -D "$PGDATA" -U postgres --auth-local=peer --auth-host=scram-sha-256 \
    --pwfile="$pwfile" >/dev/null
  rm -f "$pwfile"
  echo "host all all 0.0.0.0/0 scram-sha-256" >>"$PGDATA/pg_hba.conf"
  echo "host all all ::/0 scram-sha-256" >>"$PGDATA/pg_hba.conf"
  # A server on the Unix socket only, to create the database.
  "$BIN/pg_ctl" -D "$PGDATA" -o "-c listen_addresses='' -k /tmp" -w -t 60 start >/dev/null
  "$BIN/createdb" -h /tmp -U postgres "$POSTGRES_DB"
  "$BIN/pg_ctl" -D "$PGDATA" -w -t 60 stop >/dev/null
  echo "ems-postgres: created the cluster and the database $POSTGRES_DB"
fi
exec "$BIN/postgres" -D "$PGDATA" -c listen_addresses='*' -k /tmp "$@"
