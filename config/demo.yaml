# `make demo`: capwatchd on the simulator, sped up. The simulated GRBL runs
# 20x real time, a slot comes every 12 s, and the bed grows 10 minutes per
# slot, so a few scans show a real growth history in a minute.
rail:
  sim_speedup: 20.0
  settle_s: 0.1
light:
  warmup_s: 0.0
schedule:
  interval_min: 0.2
simulator:
  start_h: 36.0
  bed_time_scale: 50.0
storage:
  state_dir: demo/state
