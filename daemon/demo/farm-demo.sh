#!/usr/bin/env bash
# `make demo`'s daemon run, as one room of a farm: a Mosquitto broker and a
# throwaway PostgreSQL cluster of the demo's own (pg_virtualenv), capwatchd
# on the simulator publishing to the broker, `capwatch farm ingest` writing
# every message into PostgreSQL, then the farm's plan, rooms and a history.
#
# Usage: farm-demo.sh BUILD DEMO CYCLES    (reads $DEMO/capwatchd.yaml, writes $DEMO/capwatchd-farm.yaml)
set -euo pipefail
build=$1 demo=$2 cycles=$3
if [[ -z ${PGHOST:-} ]]; then
    # Re-run inside a temporary cluster; pg_virtualenv sets PG* and drops it after.
    command -v pg_virtualenv > /dev/null || { echo "farm-demo: pg_virtualenv (Debian's postgresql-common) is missing" >&2; exit 1; }
    exec pg_virtualenv "$0" "$@"
fi
command -v mosquitto > /dev/null || { echo "farm-demo: mosquitto is missing" >&2; exit 1; }
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
mkdir -p "$demo/broker"
{
    [[ $(id -u) == 0 ]] && echo "user root"
    echo "listener $port 127.0.0.1"
    echo "allow_anonymous true"
    echo "persistence true"
    echo "persistence_location $demo/broker/"
    echo "max_queued_messages 100000"
    echo "log_dest file $demo/broker/mosquitto.log"
} > "$demo/broker/mosquitto.conf"
mosquitto -c "$demo/broker/mosquitto.conf" &
broker=$!
ingest=
cleanup() { [[ -n $ingest ]] && kill "$ingest" 2> /dev/null; kill "$broker" 2> /dev/null; wait 2> /dev/null || true; }
trap cleanup EXIT
for _ in $(seq 50); do (echo > "/dev/tcp/127.0.0.1/$port") 2> /dev/null && break; sleep 0.1; done

config=$demo/capwatchd-farm.yaml
cp "$demo/capwatchd.yaml" "$config"
cat >> "$config" << YAML
mqtt:
  enabled: true
  room: demo-room
  port: $port
YAML
echo "== the farm: a broker on 127.0.0.1:$port and a PostgreSQL cluster of the demo's own; capwatch farm ingest subscribes"
"$build/capwatch" --config "$config" farm ingest --log-level warn &
ingest=$!
echo "== running the daemon, capwatchd, on the simulated rig: $cycles scans, one per 12 s slot (10 bed minutes each),"
echo "   publishing each scan, its events and the harvest list to capwatch/demo-room/#"
"$build/capwatchd" --config "$config" --cycles "$cycles"
sleep 2 # the last messages reach PostgreSQL
kill "$ingest"
wait "$ingest" || true
ingest=
echo
echo "== capwatch farm rooms: every room's last scan, and what needs attention"
"$build/capwatch" farm rooms
echo
echo "== capwatch farm plan: per room, caps ready now and forecast ready within 6, 12, 24 h"
last=$("$build/capwatch" scans --db "$demo/state/growth.db" --csv | tail -n 1 | cut -d, -f2)
"$build/capwatch" farm plan --at "$last"
id=$("$build/capwatch" mushrooms --db "$demo/state/growth.db" --csv | sed -n 2p | cut -d, -f1)
if [[ -n $id ]]; then
    echo
    echo "== capwatch farm history demo-room $id: one mushroom, from the farm's database"
    "$build/capwatch" farm history demo-room "$id" | head -8
fi
