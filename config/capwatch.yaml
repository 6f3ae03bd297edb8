# capwatch on the Jetson Orin Nano rig: ZED Mini on a GRBL rail, light panel
# on a GPIO line. Install as /etc/capwatch/capwatch.yaml.

camera:
  backend: zed
  device: /dev/capwatch-zed    # the udev rules' name; /dev/videoN, or "auto" (USB vendor 2b03, serial below)
  serial: "12345678"           # auto: which ZED, when there are several
  calibration_file: /etc/capwatch/SN12345678.conf   # ZED factory calibration, by serial
  width: 1280
  height: 720
  fx: 693.0                    # of the rectified left image; read from the calibration at start
  fy: 693.0
  cx: 639.5
  cy: 359.5
  depth_unit_mm: 0.1
  height_mm: 749.0             # measured optical centre to casing
  baseline_mm: 63.0
  fps: 15.0
  exposure: 300                # fixed (V4L2 units): the light panel is the only light
  gain: 40
  min_depth_mm: 450.0          # the stereo search covers this range (caps to the casing)
  max_depth_mm: 1100.0
  specular_fill_radius_mm: 15.0  # a cap's highlight reads as a pit; pits up to twice this wide are refilled (0: off)
  min_texture_dn: 1.5          # no depth where the RMS grey step along the rows is under this (ZED's texture confidence; 0: off)
  grab_timeout_s: 2.0
  max_failures: 3              # failed grabs (USB reset and reopen between) before "camera lost"

rail:
  backend: grbl
  port: /dev/capwatch-rail     # the udev rules' name; /dev/ttyACM0, or "auto" (by usb_id)
  usb_id: ""                   # auto: "VID:PID[:SERIAL]", e.g. 2341:0043; empty = any Arduino/USB-serial
  baud: 115200
  first_stop_mm: 0.0
  stops: 17
  spacing_mm: 60.0
  travel_mm: 1000.0
  feed_mm_per_min: 3000.0
  settle_s: 0.5
  home_each_scan: true
  axis: "Y"                    # the GRBL axis the rail's stepper is wired to
  steps_per_mm: 80.0           # checked against $101 at start-up
  accel_mm_per_s2: 200.0       # checked against $121; sizes the move timeouts
  homing: true                 # $H at start-up; needs $22=1 and a switch
  home_at_max: false           # the switch is at rail 0 (true: at travel_mm)
  allow_unlock: false          # $X after an alarm only if homing is off and you allow it
  write_settings: false        # true: write $101/$111/$121/$131/$22 when they differ
  park_mm: 0.0                 # where the rail waits between scans
  position_tolerance_mm: 0.05
  banner_timeout_s: 3.0        # the Arduino's bootloader takes ~2 s after the port opens
  reply_timeout_s: 2.0
  homing_timeout_s: 60.0

light:
  backend: gpio
  chip: gpiochip0
  line: 144                    # offset on the chip, or a line name
  active_low: false
  warmup_s: 1.0

# Switches that abort a scan while asserted (the scan is stored as failed,
# the rail stopped, the lights off):
# switches:
#   - name: door
#     chip: gpiochip0
#     line: "PQ.06"
#     active_low: true         # a closed door pulls the line low

bed:
  x_min_mm: -290.0
  x_max_mm: 290.0
  y_min_mm: -150.0
  y_max_mm: 1050.0

stitch:
  method: orthographic
  strip_px: 100            # the paper's (row-append) template strip height, frame px
  search_x_mm: 4.0
  search_y_mm: 6.0
  match_half_width_mm: 400.0   # strips are matched over this much bed either side of the rail
  match_strip_mm: 70.0         # orthographic strips: this long along the rail
  match_max_height_mm: 8.0     # ... on the casing only: cells this far above or below it, or
                               #   beside a step this high (caps, rims), are left out
  min_score: 0.5
  mm_per_px: 1.0
  average_reach_mm: 65.0   # heights average the frames whose centre is this near (noisier
                           #   depth: 90 averages three frames, ~10 % more stitch time)
  rail_sigma_mm: 0.3
  match_sigma_mm: 0.1
  self_calibrate: true     # solve roll, pitch, depth scale, rail scale and drift from each scan
  height_sigma_mm: 2.0     # how far camera.height_mm may be off (the optical centre is inside the
                           #   ZED's body, the casing is rough: a tape finds it to ~2 mm)
  depth_scale_sigma: 0.01
  rail_scale_sigma: 0.005
  solve_rail_scale: true   # follow the matched steps' scale along the rail (false: anchored on
                           #   the reported positions)
  rail_scale_min_error: 0.001  # ... but a scale within this of 1 is the matched steps' own bias
                               #   (0.03-0.06 %): the reported rail is kept
  rail_scale_carry_sigma: 0.0002  # ... given the previous scan's reading (it is carried scan to scan:
                                  #   one scan reads it to ~0.04 %)
  solve_yaw: true          # the camera's yaw from the bins' long rims (false, or no rims in
                           #   view: the last scan's yaw, else none)
  bin_width_mm: 0.0        # the bins' outer width across the rail, rim to rim, measured with a
                           #   steel rule at install (0: not known). The depth, the height and the
                           #   rail cannot tell a bigger world from a nearer one; this length can.
                           #   stitch.json's rig.bin_width_mm shows what each scan reads
  bin_width_sigma_mm: 0.5  # ... how well it is known
  drift_sigma_mm_per_m: 10.0
  drift_carry_sigma_mm_per_m: 0.5  # ... given the previous scan's (the drift is carried scan to scan)

segment:
  method: watershed        # watershed | rd-guidenet (the paper's)
  max_cap_diameter_mm: 70.0    # largest cap expected
  min_cap_area_mm2: 40.0   # smaller instances are specks
  min_cap_edge_mm: 3.0     # a cap's rim stands at least this above the casing
  cap_colour_share: 0.22   # cap pixels are this share of the casing-to-cap contrast brighter
  min_dynamic_mm: 2.2      # a height peak this far above its saddle is a cap of its own
  split_min_dynamic_mm: 0.5  # ... or this far, where the previous scan saw two caps (tracking)
  reclaim_grow_mm: 2.0     # a cap the previous scan saw, found again where it stood, may grow this much
  max_unmeasured_share: 0.5  # an instance with more of its cells unmeasured (no depth, or filled
                             #   in from neighbours) stands on missing depth: not a cap
  far_side_loss_share:     # a cap side seen obliquely loses this x its height x the view's tangent of
                           #   outline to the stereo's occlusion; centre and diameter make it up (0: off).
                           #   It is the depth engine's (camera.backend zed, or simulator.depth):
    stereo: 0.0            #   the zed backend's matcher keeps the far sides (seeds 101 and 317: the
                           #   bed's two sides level to 0.2-0.3 mm at 0, 1.2 mm apart at 0.106)
    synthetic: 0.106       #   the simulator's model drops them: fitted on its seeds 101-103
  cap_top_smooth_mm: 5.0      # a cap's top is taken on heights averaged over this box (noise lifts the raw top)
  shading_max_shift_mm: 1.5   # outlines sit toward the light; the depth's edges say how far along the rail,
                              #   and every centre moves back (0: off). More than this is warned, not moved
  shading_min_cap_area_mm2: 150.0  # ... measured on caps at least this big, where they face casing
  shading_min_caps: 12        #   ... and on at least this many, or nothing moves
  smooth_sigma_mm: 1.0     # height smoothing before the flood
  structure_run_mm: 100.0  # level runs this long are bin rims or walls
  min_marker_separation_mm: 19.5   # rd-guidenet: closer depth peaks are one cap

schedule:
  interval_min: 10.0
  processing_stall_s: 0      # processing a scan longer holds back the watchdog (0: 2 intervals, >= 60 s)

storage:
  state_dir: /var/lib/capwatch
  min_free_mb: 500.0          # the boot self-test fails below it; retention keeps above it
  reserve_mb: 2.0             # held back so a full disk can still record the failed scan
  raw_frames:                 # each scan's frames, for re-processing after an upgrade or a bad day
    keep: true
    max_age_h: 24.0           # about 40 MB a scan, 5.7 GB a day: a day at most
    max_mb: 4000.0
  exports:                    # mosaics, overlays, labels.png, scan.json (the database is kept forever)
    max_age_h: 2160.0         # 90 days
    max_mb: 20000.0

api:
  enabled: true
  bind: 127.0.0.1              # another address (a picking robot on the LAN) needs a token
  port: 8080
  token: ""                    # "Authorization: Bearer <token>"; required off loopback
  requests_per_s: 20.0         # per client address (a burst of twice as many), then 429

# MQTT out of this room (daemon/README.md, "MQTT"): status, each scan, the
# harvest list and events, and Home Assistant discovery. Off until a room
# name and a broker are set.
mqtt:
  enabled: false
  room: room-1                 # this room in topics: capwatch/room-1/...
  host: broker.farm.lan        # off this machine: TLS (ca_file) or allow_plaintext: true
  port: 8883
  ca_file: /etc/capwatch/farm-ca.pem
  cert_file: ""                # a client certificate, if the broker asks for one
  key_file: ""
  username: ""
  password_file: ""            # the password alone in a file the capwatch user reads
  keepalive_s: 30
  ack_timeout_s: 20            # a message unacknowledged this long: the connection is stalled
  outbox_max_mb: 50            # unsent messages kept while the broker is away (oldest scan summaries go first)
  discovery: true              # Home Assistant MQTT discovery
