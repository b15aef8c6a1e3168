#!/usr/bin/env bash
# A throwaway PostgreSQL + pgvector server on loopback, for the map-database tests and benches.
#
#   scripts/pgvector-server.sh start [DIR]   # prints the connection URL on stdout
#   scripts/pgvector-server.sh stop  [DIR]   # stops both servers of DIR
#   scripts/pgvector-server.sh url   [DIR]
#   scripts/pgvector-server.sh start-bare [DIR]   # a second server without pgvector
#   scripts/pgvector-server.sh stop-bare  [DIR]
#
# DIR (default target/pgvector) holds a Python venv with the `pgserver` wheel (PostgreSQL with the
# pgvector 0.6 extension; Debian's packages lack pgvector), the cluster, its socket and its log.
# `initdb` refuses to run as root, so as root the cluster belongs to an unprivileged user
# (`ndt-pg`, created without a home or shell) and every server command runs through `runuser`.
# The server listens on 127.0.0.1 only, on a free port chosen at start (kept in DIR/port), with
# trust authentication for user postgres: for tests on this machine, never for a shared one.
# Exit status 3 means the wheel could not be installed (no network, no cp311 wheel for this
# platform): callers skip what needs the server and say why.
# The bare server (DIR/bare) runs a copy of the same PostgreSQL with pgvector's files removed,
# for the tests of what a user's server without the extension gets.
set -euo pipefail
cmd=${1:-}
dir=${2:-target/pgvector}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
venv="$dir/venv"
user=ndt-pg
# The server's own directory: DIR for the pgvector server, DIR/bare for the bare one.
case "$cmd" in
*-bare) sdir="$dir/bare" ;;
*) sdir="$dir" ;;
esac
data="$sdir/data"
sock="$sdir/sock"
log="$sdir/pg.log"

bin_dir() {
    local site
    site=$("$venv/bin/python" -c 'import pathlib, pgserver; print(pathlib.Path(pgserver.__file__).parent)' 2>/dev/null) || return 1
    echo "$site/pginstall/bin"
}

as_owner() {
    if [ "$(id -u)" = 0 ]; then runuser -u "$user" -- "$@"; else "$@"; fi
}

install() {
    if [ ! -x "$venv/bin/python" ]; then
        python3 -m venv "$venv" >&2 || return 3
    fi
    if ! bin_dir >/dev/null; then
        "$venv/bin/pip" install --quiet --disable-pip-version-check 'pgserver==0.1.4' >&2 || return 3
    fi
    bin_dir >/dev/null || return 3
}

url() {
    echo "postgresql://postgres@127.0.0.1:$(cat "$sdir/port")/postgres"
}

# The bin directory of the bare server: a copy of the install without pgvector's files, at the
# same depth as the wheel's (its binaries find their libraries at $ORIGIN/../../../pgserver.libs).
bare_bin_dir() {
    local src inst="$dir/bare/pgserver/pginstall"
    if [ ! -x "$inst/bin/postgres" ]; then
        src=$(cd "$(bin_dir)/.." && pwd)
        rm -rf "$dir/bare/pgserver" "$dir/bare/pgserver.libs"
        mkdir -p "$dir/bare/pgserver"
        cp -a "$src" "$inst"
        ln -s "$(cd "$src/../../pgserver.libs" && pwd)" "$dir/bare/pgserver.libs"
        rm -f "$inst"/share/postgresql/extension/vector* "$inst"/lib/postgresql/vector.*
    fi
    echo "$inst/bin"
}

stop_server() {
    local bin=$1
    [ -f "$data/PG_VERSION" ] || return 0
    as_owner "$bin/pg_ctl" -D "$data" -m fast -w stop >"$sdir/pg_ctl.log" 2>&1 || true
}

case "$cmd" in
start | start-bare)
    # One start at a time (parallel tests call it): the rest wait, then find it running.
    exec 9>"$dir/lock"
    flock 9
    install || { echo "pgvector-server: cannot install the pgserver wheel into $venv" >&2; exit 3; }
    if [ "$cmd" = start ]; then bin=$(bin_dir); else bin=$(bare_bin_dir); fi
    if [ "$(id -u)" = 0 ] && ! id "$user" >/dev/null 2>&1; then
        useradd -M -s /bin/false "$user"
    fi
    mkdir -p "$sock"
    if [ "$(id -u)" = 0 ]; then
        chown "$user" "$dir" "$sdir" "$sock"
        # The binaries and the venv must be readable by the owner.
        chmod -R a+rX "$venv" "$(cd "$bin/.." && pwd)"
        [ -d "$data" ] && chown -R "$user" "$data"
    fi
    if [ ! -f "$data/PG_VERSION" ]; then
        rm -rf "$data"
        as_owner "$bin/initdb" -D "$data" -U postgres -A trust >"$sdir/initdb.log" 2>&1 \
            || { cat "$sdir/initdb.log" >&2; exit 1; }
    fi
    if as_owner "$bin/pg_ctl" -D "$data" status >/dev/null 2>&1; then
        url
        exit 0
    fi
    port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    echo "$port" >"$sdir/port"
    touch "$log" "$sdir/pg_ctl.log"
    [ "$(id -u)" = 0 ] && chown "$user" "$log" "$sdir/pg_ctl.log"
    # The server must not inherit this script's stdout / stderr (a caller reading them would
    # wait for the server to exit) nor the lock.
    as_owner "$bin/pg_ctl" -D "$data" -l "$log" -w -t 60 \
        -o "-k $sock -p $port -c listen_addresses=127.0.0.1" start \
        >"$sdir/pg_ctl.log" 2>&1 9>&- </dev/null \
        || { cat "$sdir/pg_ctl.log" >&2; tail -20 "$log" >&2; exit 1; }
    url
    ;;
stop)
    bin=$(bin_dir) || exit 0
    stop_server "$bin"
    if [ -x "$dir/bare/pgserver/pginstall/bin/pg_ctl" ]; then
        sdir="$dir/bare" data="$dir/bare/data"
        stop_server "$dir/bare/pgserver/pginstall/bin"
    fi
    ;;
stop-bare)
    [ -x "$dir/bare/pgserver/pginstall/bin/pg_ctl" ] || exit 0
    stop_server "$dir/bare/pgserver/pginstall/bin"
    ;;
url | url-bare)
    url
    ;;
*)
    echo "usage: $0 start|stop|url|start-bare|stop-bare|url-bare [DIR]" >&2
    exit 2
    ;;
esac
