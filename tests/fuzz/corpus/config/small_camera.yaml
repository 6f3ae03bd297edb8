# The small simulated camera the CLI, daemon and web tests run on: a quarter
# of the ZED's resolution with the same field of view, so a scan takes about
# a second. Read by tests/support/small_rig.h and tests/web/page_test.py.
camera:
  width: 320
  height: 180
  fx: 173.25
  fy: 173.25
  cx: 159.5
  cy: 89.5
stitch:
  strip_px: 25
  mm_per_px: 4.0
