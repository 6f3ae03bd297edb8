#!/usr/bin/env bash
# make bench-farm: a farm of ROOMS rooms (~CAPS caps a bed, a scan every
# 10 minutes) through one Mosquitto broker into one PostgreSQL cluster of its
# own (pg_virtualenv). Reports:
#   - what the rooms published, and how fast the broker took it;
#   - the ingester's throughput as a multiple of real time (the farm's hours
#     ingested per hour of wall time), with its CPU and peak RSS;
#   - the broker's CPU and peak RSS over the run;
#   - the harvest plan's query time over a year of data.
# Usage: farm-bench.sh BUILD [ROOMS] [HOURS] [CAPS]
set -euo pipefail
build=$1 rooms=${2:-50} hours=${3:-6} caps=${4:-300}
if [[ -z ${PGHOST:-} ]]; then
    exec pg_virtualenv "$0" "$@"
fi
work=$(mktemp -d)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
{
    [[ $(id -u) == 0 ]] && echo "user root"
    echo "listener $port 127.0.0.1"
    echo "allow_anonymous true"
    echo "max_queued_messages 0"     # the ingester's session holds the whole run while it is away
    echo "log_dest none"
} > "$work/mosquitto.conf"
mosquitto -c "$work/mosquitto.conf" &
broker=$!
trap 'kill $broker 2> /dev/null; rm -rf "$work"' EXIT
for _ in $(seq 50); do (echo > "/dev/tcp/127.0.0.1/$port") 2> /dev/null && break; sleep 0.1; done

# The ingester's persistent session and the schema first; then it is away
# while the rooms publish, so what it drains afterwards is its own speed.
"$build/capwatch" farm ingest --broker-port "$port" --run-for-s 2 --log-level warn > /dev/null
"$build/capwatch-farm-bench" publish --broker-port "$port" --rooms "$rooms" --hours "$hours" --caps "$caps" --dir "$work/rooms"

python3 - "$build" "$port" "$hours" "$broker" << 'PY'
import resource, subprocess, sys, time
build, port, hours, broker = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
idle = 3.0
t = time.monotonic()
out = subprocess.run([f"{build}/capwatch", "farm", "ingest", "--broker-port", port, "--idle-exit-s", str(idle),
                      "--log-level", "warn"], check=True, capture_output=True, text=True).stdout.strip()
wall = time.monotonic() - t - idle
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(f"  {out}")
print(f"farm ingest: {hours:.1f} h of the farm in {wall:.1f} s: {hours * 3600 / wall:.0f}x real time")
print(f"  ingester CPU {ru.ru_utime + ru.ru_stime:.1f} s, peak RSS {ru.ru_maxrss / 1024:.0f} MB")
stat = open(f"/proc/{broker}/stat").read().split(")")[1].split()
hz = 100
cpu = (int(stat[11]) + int(stat[12])) / hz
hwm = [l for l in open(f"/proc/{broker}/status") if l.startswith("VmHWM")][0].split()[1]
print(f"mosquitto over the run: CPU {cpu:.1f} s, peak RSS {int(hwm) / 1024:.0f} MB")
PY
"$build/capwatch-farm-bench" plan-year --rooms "$rooms"
