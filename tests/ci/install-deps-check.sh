#!/usr/bin/env bash
# .ci/install-deps --check against a fake dpkg-query and apt-cache on PATH:
# a browser package that Debian ships but that is not installed is an error
# (exit 1), one the distribution lacks a skip (77), all installed 0.
#
# The fake apt-cache prints the Candidate line first and then a long version
# table, as the real one does, after a pause: a check written as
# `apt-cache policy PKG | grep -q ...` under pipefail sees apt-cache die of
# SIGPIPE and calls the package "not packaged" every time.
set -uo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
fake=$(mktemp -d)
trap 'rm -rf "$fake"' EXIT
failures=0
expect() { # expect RC WHAT-IN-OUTPUT DESCRIPTION
    local out rc
    out=$(PATH="$fake:$PATH" "$repo/.ci/install-deps" --check browser 2>&1)
    rc=$?
    if [[ $rc -ne $1 || $out != *"$2"* ]]; then
        echo "FAIL: $3: exit $rc (wanted $1), output: $out"
        failures=$((failures + 1))
    else
        echo "ok: $3"
    fi
}
write_fakes() { # write_fakes INSTALLED(yes|no) CANDIDATE
    cat > "$fake/dpkg-query" <<DPKG
#!/usr/bin/env bash
[[ $1 == yes ]] && printf 'install ok installed' || exit 1
DPKG
    cat > "$fake/apt-cache" <<APT
#!/usr/bin/env bash
printf '%s:\n  Installed: (none)\n  Candidate: %s\n  Version table:\n' "\$2" "$2"
sleep 0.1
for i in \$(seq 1 20000); do printf '     %s-%d 500\n        500 http://deb.debian.org/debian bookworm/main amd64 Packages\n' "$2" "\$i"; done
APT
    chmod +x "$fake/dpkg-query" "$fake/apt-cache"
}

write_fakes no "120.0.6099.224-1~deb12u1"
expect 1 "chromium is packaged here but not installed" "Debian 12 without chromium installed: an error, not a skip"
write_fakes no "(none)"
expect 77 "chromium is not packaged on this distribution" "a distribution without the packages: a skip, with the reason"
write_fakes yes "(none)"
expect 0 "" "everything installed"
exit $((failures > 0))
