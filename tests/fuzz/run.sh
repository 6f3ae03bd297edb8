#!/usr/bin/env bash
# make fuzz: builds the libFuzzer harnesses with clang (ASan and UBSan on)
# in FUZZ_BUILD and runs each for SECONDS, starting from its seed corpus.
# Prints each harness's executions and crashes; a crash's input lands in
# FUZZ_BUILD/crashes/<harness>/ (copy it into tests/fuzz/corpus/<harness>/
# once fixed: the replay test then keeps it fixed). Exit 1 on any crash.
#
# Usage: tests/fuzz/run.sh FUZZ_BUILD [SECONDS] [HARNESS...]
set -uo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:?fuzz build dir}
seconds=${2:-60}
shift 2 || shift $#
harnesses=("$@")
[[ ${#harnesses[@]} -gt 0 ]] || harnesses=(grbl config capture_set api)
clang=$(command -v clang++ || command -v clang++-14 || true)
[[ -n $clang ]] || { echo "fuzz: clang++ is missing (.ci/install-deps host installs clang)" >&2; exit 1; }
cmake -S "$repo" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER="$clang" \
    -DCAPWATCH_FUZZ=ON -DCAPWATCH_WERROR=OFF > "$build.configure.log" 2>&1 || { cat "$build.configure.log"; exit 1; }
targets=()
for h in "${harnesses[@]}"; do targets+=("fuzz_$h"); done
ninja -C "$build" "${targets[@]}" || exit 1
status=0
printf '%-12s %12s %10s %8s\n' harness executions exec/s crashes
for h in "${harnesses[@]}"; do
    work="$build/corpus/$h"
    crashes="$build/crashes/$h"
    rm -rf "$crashes" # this run's crashes only
    mkdir -p "$work" "$crashes"
    cp -n "$repo/tests/fuzz/corpus/$h/"* "$work/" 2> /dev/null || true
    log="$build/fuzz_$h.log"
    "$build/tests/fuzz_$h" "$work" -max_total_time="$seconds" -artifact_prefix="$crashes/" -print_final_stats=1 \
        -rss_limit_mb=2048 -timeout=10 > "$log" 2>&1
    rc=$?
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
    found=$(find "$crashes" -type f | wc -l)
    printf '%-12s %12s %10s %8s\n' "$h" "${execs:-?}" "${rate:-?}" "$found"
    if [[ $rc -ne 0 || $found -gt 0 ]]; then
        status=1
        echo "  see $log and $crashes/" >&2
    fi
done
exit $status
