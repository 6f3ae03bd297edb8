#!/bin/sh
# Runs page_test.py with the system Python (Debian's python3-selenium lives
# there, not in a pyenv or venv first on PATH). Exit 77: skipped.
[ -x /usr/bin/python3 ] || { echo "skipped: no /usr/bin/python3"; exit 77; }
exec /usr/bin/python3 "$(dirname "$0")/page_test.py" "$@"
