"""What the Python test scripts share: a failure that says what went wrong
and exits 1 (ctest reads the exit status)."""
import sys


def fail(message):
    print("FAIL: " + message)
    sys.exit(1)


def check(condition, message):
    if not condition:
        fail(message)
