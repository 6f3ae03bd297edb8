#!/usr/bin/env bash
# systemd-analyze verify on capwatchd.service, with ExecStart pointed at the
# binary just built (verify checks that it exists). A copy whose binary is
# missing must fail, so a verify that always passes would be noticed.
set -euo pipefail
unit=$1 daemon=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sed "s|/usr/bin/capwatchd|$daemon|" "$unit" > "$work/capwatchd.service"
out=$(systemd-analyze verify "$work/capwatchd.service" 2>&1) || { echo "$out"; exit 1; }
# verify prints warnings without failing: treat any line about our unit as an error.
if grep -q "capwatchd.service" <<< "$out"; then echo "$out"; exit 1; fi
mkdir "$work/broken"
sed "s|/usr/bin/capwatchd|$work/no-such-capwatchd|" "$unit" > "$work/broken/capwatchd.service"
if systemd-analyze verify "$work/broken/capwatchd.service" > /dev/null 2>&1; then
    echo "systemd-analyze verify accepted a unit whose binary is missing"; exit 1
fi
grep -q '^Type=notify$' "$unit"
grep -q '^WatchdogSec=' "$unit"
grep -q '^DevicePolicy=closed$' "$unit"
echo "capwatchd.service verified"
