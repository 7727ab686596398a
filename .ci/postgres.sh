# shellcheck shell=bash
# Sourced by .ci/run before the tests: a throw-away PostgreSQL server on 127.0.0.1 for the
# Optuna RDB storage test (tests/tuning/test_postgres.py). On success it exports
#   GRASPSTATE_TEST_POSTGRES_URL=postgresql://graspstate:<password>@127.0.0.1:<port>/graspstate_test
# and stops the server when the sourcing shell exits. On failure it prints why and returns
# without failing CI itself; the test then fails (CI=true) and names this script.
# Needs: Debian's postgresql package (installed here with apt-get when missing and we are root,
# unless GRASPSTATE_PG_NO_INSTALL is set, as the tests do outside CI).

_gs_pg_log() { echo "postgres.sh: $*" >&2; }

_gs_pg_bindir() {
  local d
  d=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1)
  if [ -n "$d" ] && [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ]; then
    echo "$d"
    return 0
  fi
  return 1
}

_gs_pg_as() {  # run a command as the server's owner (initdb and postgres refuse root)
  if [ "$(id -u)" -eq 0 ]; then
    runuser -u "$_GS_PG_OWNER" -- "$@"
  else
    "$@"
  fi
}

_gs_pg_setup() {
  local bindir port password tmp
  if ! bindir=$(_gs_pg_bindir); then
    if [ -n "${GRASPSTATE_PG_NO_INSTALL:-}" ]; then
      _gs_pg_log "PostgreSQL is not installed (apt-get install postgresql; CI installs it itself)"
      return 1
    fi
    if [ "$(id -u)" -ne 0 ]; then
      _gs_pg_log "PostgreSQL is not installed and we are not root: cannot apt-get install it"
      return 1
    fi
    _gs_pg_log "installing Debian's postgresql package (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get -qq update >/dev/null || { _gs_pg_log "apt-get update failed"; return 1; }
    apt-get -qq install -y --no-install-recommends postgresql >/dev/null \
      || { _gs_pg_log "apt-get install postgresql failed"; return 1; }
    bindir=$(_gs_pg_bindir) || { _gs_pg_log "no initdb under /usr/lib/postgresql/*/bin"; return 1; }
  fi
  if [ "$(id -u)" -eq 0 ]; then
    _GS_PG_OWNER=postgres
    id postgres >/dev/null 2>&1 || { _gs_pg_log "no 'postgres' system user"; return 1; }
  else
    _GS_PG_OWNER=$(id -un)
  fi
  port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])') \
    || { _gs_pg_log "cannot find a free port"; return 1; }
  password=$(python3 -c 'import secrets; print(secrets.token_hex(16))') || return 1
  tmp=$(mktemp -d /tmp/graspstate-pg.XXXXXX) || return 1
  _GS_PG_DIR=$tmp
  chmod 755 "$tmp"
  [ "$(id -u)" -ne 0 ] || chown "$_GS_PG_OWNER" "$tmp"
  _gs_pg_as "$bindir/initdb" -D "$tmp/data" -U postgres --auth-local=trust \
    --auth-host=scram-sha-256 -E UTF8 >"$tmp/initdb.log" 2>&1 \
    || { _gs_pg_log "initdb failed:"; tail -n 20 "$tmp/initdb.log" >&2; return 1; }
  _gs_pg_as "$bindir/pg_ctl" -D "$tmp/data" -l "$tmp/server.log" -w -t 60 \
    -o "-c listen_addresses=127.0.0.1 -p $port -k $tmp -c fsync=off" start >/dev/null \
    || { _gs_pg_log "server did not start:"; tail -n 20 "$tmp/server.log" >&2; return 1; }
  _GS_PG_BINDIR=$bindir
  _gs_pg_as "$bindir/psql" -X -q -v ON_ERROR_STOP=1 -h "$tmp" -p "$port" -U postgres \
    -d postgres >/dev/null <<SQL || { _gs_pg_log "creating the test role and database failed"; return 1; }
CREATE ROLE graspstate LOGIN PASSWORD '$password';
CREATE DATABASE graspstate_test OWNER graspstate;
SQL
  export GRASPSTATE_TEST_POSTGRES_URL="postgresql://graspstate:$password@127.0.0.1:$port/graspstate_test"
  _gs_pg_log "PostgreSQL $("$bindir/postgres" --version | awk "{print \$3}") on 127.0.0.1:$port, database graspstate_test (data in $tmp)"
  return 0
}

_gs_pg_stop() {
  if [ -n "${_GS_PG_BINDIR:-}" ] && [ -n "${_GS_PG_DIR:-}" ]; then
    _gs_pg_as "$_GS_PG_BINDIR/pg_ctl" -D "$_GS_PG_DIR/data" -m fast -w stop >/dev/null 2>&1 || true
  fi
  [ -z "${_GS_PG_DIR:-}" ] || rm -rf "$_GS_PG_DIR"
}

if [ -n "${GRASPSTATE_TEST_POSTGRES_URL:-}" ]; then
  _gs_pg_log "using the server given in GRASPSTATE_TEST_POSTGRES_URL"
elif _gs_pg_setup; then
  # Stop our server when the sourcing shell exits, after any EXIT trap it already had.
  _gs_pg_prev_trap=$(trap -p EXIT | sed -E "s/^trap -- '(.*)' EXIT$/\1/")
  # shellcheck disable=SC2064
  trap "${_gs_pg_prev_trap:+$_gs_pg_prev_trap; }_gs_pg_stop" EXIT
else
  _gs_pg_log "no PostgreSQL server for the tests; tests/tuning/test_postgres.py will fail in CI"
  _gs_pg_stop
fi
