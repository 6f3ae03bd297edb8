# capwatch on the Jetson Orin Nano rig: ZED Mini on a GRBL rail, light panel
# on a GPIO line. Install as /etc/capwatch/capwatch.yaml.

camera:
  backend: zed
  device: /dev/video0          # or the udev name, e.g. /dev/capwatch-camera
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

rail:
  backend: grbl
  port: /dev/ttyACM0           # or "auto" (USB id), or /dev/capwatch-rail from the udev rules
  baud: 115200
  first_stop_mm: 0.0
  stops: 17
  spacing_mm: 60.0
  travel_mm: 1000.0
  feed_mm_per_min: 3000.0
  settle_s: 0.5
  home_each_scan: true

light:
  backend: gpio
  chip: gpiochip0
  line: 144                    # offset on the chip, or a line name
  active_low: false
  warmup_s: 1.0

bed:
  x_min_mm: -290.0
  x_max_mm: 290.0
  y_min_mm: -150.0
  y_max_mm: 1050.0

stitch:
  method: orthographic
  strip_px: 100
  search_x_mm: 4.0
  search_y_mm: 6.0
  match_half_width_mm: 400.0   # strips are matched over this much bed either side of the rail
  min_score: 0.5
  mm_per_px: 1.0
  average_reach_mm: 65.0   # heights average the frames whose centre is this near (noisier
                           #   depth: 90 averages three frames, ~10 % more stitch time)
  rail_sigma_mm: 0.3
  match_sigma_mm: 0.1

segment:
  method: watershed        # watershed | rd-guidenet (the paper's)
  max_cap_diameter_mm: 70.0    # largest cap expected
  min_cap_area_mm2: 40.0   # smaller instances are specks
  min_cap_edge_mm: 3.0     # a cap's rim stands at least this above the casing
  cap_colour_share: 0.22   # cap pixels are this share of the casing-to-cap contrast brighter
  min_dynamic_mm: 1.5      # a height peak this far above its saddle is a cap of its own
  smooth_sigma_mm: 1.0     # height smoothing before the flood
  structure_run_mm: 100.0  # level runs this long are bin rims or walls
  min_marker_separation_mm: 19.5   # rd-guidenet: closer depth peaks are one cap

schedule:
  interval_min: 10.0

storage:
  state_dir: /var/lib/capwatch
