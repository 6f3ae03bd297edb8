#!/usr/bin/env bash
# Runs the whole ctest suite with CPU hogs beside it, one per core of a
# 2-core machine by default: a busy machine must make the tests slower,
# never red (their limits follow measured speed, not fixed times).
#
# Usage: tests/under-load.sh BUILD_DIR [JOBS] [HOGS]
set -euo pipefail
build=${1:?build dir}
jobs=${2:-2}
hogs=${3:-2}
pids=()
cleanup() { [[ ${#pids[@]} -eq 0 ]] || kill "${pids[@]}" 2> /dev/null || true; }
trap cleanup EXIT
for _ in $(seq 1 "$hogs"); do
    sh -c 'while :; do :; done' &
    pids+=($!)
done
echo "under-load: $hogs CPU hogs running (pids ${pids[*]}); ctest -j $jobs"
start=$(date +%s)
cd "$build"
ctest -j "$jobs" --output-on-failure
echo "under-load: the suite passed beside $hogs CPU hogs in $(( $(date +%s) - start )) s"
