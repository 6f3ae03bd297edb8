#!/bin/sh
# Runs page_test.py with the system Python (Debian's python3-selenium lives
# there, not in a pyenv or venv first on PATH). Exit 77: skipped.
[ -x /usr/bin/python3 ] || { echo "skipped: no /usr/bin/python3"; exit 77; }
# A browser package missing where the distribution ships it is an error;
# a skip only where it does not (Ubuntu 22.04 has Chromium as a snap only).
here=$(dirname "$0")
"$here/../../.ci/install-deps" --check browser
rc=$?
if [ $rc -eq 77 ]; then
    echo "skipped: this distribution does not package the browser test's tools (see above)"
    exit 77
elif [ $rc -ne 0 ]; then
    echo "error: the browser test cannot run on a system that packages its tools (see above)"
    exit 1
fi
exec /usr/bin/python3 "$(dirname "$0")/page_test.py" "$@"
