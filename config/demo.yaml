# `make demo`: capwatchd on the simulator, sped up. The simulated GRBL runs
# 100x real time, a slot comes every 6 s, and the bed grows 10 minutes per
# slot (bed_time_scale 100), so 24 scans show four hours of growth in under
# three minutes. The API and web page are on http://127.0.0.1:8080/.
rail:
  sim_speedup: 100.0
  settle_s: 0.05
light:
  warmup_s: 0.0
schedule:
  interval_min: 0.1
simulator:
  start_h: 36.0
  bed_time_scale: 100.0
storage:
  state_dir: demo/state
