# capwatch on the built-in simulator: no hardware, everything local.
# This file is compiled into the binaries as the default configuration.
# Units are in the names; every key is optional unless marked required.

camera:
  backend: sim             # sim | zed | replay
  width: 1280              # px, rectified left image
  height: 720
  fx: 693.0                # px
  fy: 693.0
  cx: 639.5
  cy: 359.5
  depth_unit_mm: 0.1       # depth PNG value * unit = Z in mm
  height_mm: 749.0         # optical centre above the casing
  baseline_mm: 63.0        # ZED Mini stereo baseline

rail:
  backend: sim             # sim | grbl
  first_stop_mm: 0.0
  stops: 17
  spacing_mm: 60.0
  travel_mm: 1000.0
  feed_mm_per_min: 3000.0
  settle_s: 0.5
  homing: true             # $H at start-up; the switch at rail 0 (home_at_max: false)
  park_mm: 0.0
  sim_speedup: 10.0        # sim: the simulated GRBL runs 10x real time

light:
  backend: none            # none | gpio

bed:                       # region of interest, bed mm (rims included)
  x_min_mm: -290.0
  x_max_mm: 290.0
  y_min_mm: -150.0
  y_max_mm: 1050.0

stitch:
  method: orthographic     # orthographic | row-append (the paper's)
  strip_px: 100            # the paper's (row-append) template strip height, frame px
  search_x_mm: 4.0         # match search half-width across the rail
  search_y_mm: 6.0         # ... and along it
  match_half_width_mm: 400.0   # strips are matched over this much bed either side of the rail
  match_strip_mm: 70.0         # orthographic strips: this long along the rail
  match_max_height_mm: 8.0     # ... on the casing only: cells this far above or below it, or
                               #   beside a step this high (caps, rims), are left out
  min_score: 0.5           # TM_CCOEFF_NORMED under this: use the rail's offset
  mm_per_px: 1.0           # mosaic resolution
  average_reach_mm: 65.0   # heights average the frames whose centre is this near (noisier
                           #   depth: 90 averages three frames, ~10 % more stitch time)
  rail_sigma_mm: 0.3       # expected error of a reported rail position
  match_sigma_mm: 0.1      # expected error of one strip match
  self_calibrate: true     # solve the rig: roll and pitch from the casing plane, the depth scale,
                           #   the rail's scale and the carriage's drift from the overlaps
  height_sigma_mm: 2.0     # how far camera.height_mm may be off: the ZED's optical centre is
                           #   inside its body and the casing is rough, so a tape finds it to a
                           #   couple of millimetres; with the bins' width known, the scale rests
                           #   mostly on the width
  depth_scale_sigma: 0.01  # ... the stereo depth's scale
  rail_scale_sigma: 0.005  # ... the rail's steps/mm
  solve_rail_scale: true   # follow the matched steps' scale along the rail (false: anchored on
                           #   the reported positions)
  rail_scale_min_error: 0.001  # ... but a scale within this of 1 is the matched steps' own bias
                               #   (0.01-0.05 %): the reported rail is kept
  rail_scale_carry_sigma: 0.0002  # ... given the previous scan's reading (it is carried scan to scan:
                                  #   one scan reads it to ~0.04 %)
  solve_yaw: true          # the camera's yaw from the bins' long rims (false, or no rims in
                           #   view: the last scan's yaw, else none)
  bin_width_mm: 571.5      # the bins' outer width across the rail, rim to rim, measured at install
                           #   (0: not known): pins the scale, which the depth, the height and the
                           #   rail cannot split among themselves. The simulator's bins are 571.5
  bin_width_sigma_mm: 0.5  # ... how well it is known: a tape's 0.5, though the simulator's is exact
                           #   (0.1 trusts the width more than its reading deserves on a rolled rig,
                           #   which reads it 0.2-0.35 mm wide: pipeline README)
  drift_sigma_mm_per_m: 10.0   # ... the carriage's drift across the bed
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

simulator:
  scenario: default        # default | dense
  seed: 1
  start_h: 26.0            # bed time of the first scan, h after the flush began
  cap_height_scale: 1.0    # cap tops and stems times this (real beds run 0.8-1.4)
  depth: synthetic         # synthetic (a stereo-like model) | stereo (the ZED backend's matcher on
                           #   a rendered left/right pair; ~1 s more a frame)
  renderer: raster         # raster (meshes) | raymarch (the height field itself, with its own camera,
                           #   shading and depth model: the independent cross-check; ~3 s a frame)
  rig:                     # how the simulated rig departs from what it reports (the camera
                           #   section above and each frame's rail_mm): the stitcher must find these
    height_error_mm: 0.0   # true optical-centre height minus camera.height_mm
    roll_deg: 0.0          # about the rail's axis
    pitch_deg: 0.0         # about the cross-bed axis
    yaw_deg: 0.0           # about the optical axis
    drift_mm_per_m: 0.8    # the carriage's drift across the bed per metre of rail
    rail_scale_error: 0.0  # true travel / reported travel - 1 (steps/mm off)
    depth_scale_error: 0.0 # reported depth / true depth - 1
    depth_offset_mm: 0.0   # added to every reported depth
  stall_grab: 0            # fault injection: the n-th grab stalls (0: never) ...
  stall_s: 0.0             #   ... this long; past camera.grab_timeout_s it times out

schedule:
  interval_min: 10.0
  processing_stall_s: 0      # processing a scan longer holds back the watchdog (0: 2 intervals, >= 60 s)

storage:
  state_dir: capwatch-state   # relative paths are taken from the working directory
  min_free_mb: 200.0          # the boot self-test fails below it; retention keeps above it
  raw_frames:                 # each scan's frames as a capture set under <state_dir>/raw
    keep: false
    max_age_h: 24.0           # about 40 MB a scan, 5.7 GB a day
    max_mb: 4000.0
  exports:                    # mosaics, overlays, labels.png, scan.json (the database is kept forever)
    max_age_h: 2160.0         # 90 days
    max_mb: 20000.0
