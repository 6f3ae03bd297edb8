# `make demo`: capwatchd on the simulator, sped up. The simulated GRBL runs
# 100x real time, a slot comes every 12 s, and the bed grows 10 minutes per
# slot (bed_time_scale 50), so 15 scans show 2.5 hours of growth in three
# minutes. A capture takes 4-5 s on a quiet machine: the slot leaves room
# for a busy one. The Makefile writes its copy with state_dir under $(DEMO).
# The API and web page are on http://127.0.0.1:8080/.
rail:
  sim_speedup: 100.0
  settle_s: 0.05
light:
  warmup_s: 0.0
schedule:
  interval_min: 0.2
simulator:
  start_h: 36.0
  bed_time_scale: 50.0
storage:
  state_dir: demo/state
