# Golden log 1: the short-loop mine (tests/golden/README.md), cut to 360 s of sim time
# (the guard keeps 240 s for docking, so it explores for about a minute): undock,
# survey at the tether, find the first junction, turn home, relocalise at the junction
# and the tether, dock. Ground truth at 10 Hz (only the log and the scoring read it)
# keeps the log small.
name: golden-procedural
seed: 0
world:
  kind: mine
  name: tiny-mine
  seed: 5
  target_length_m: 200
  drift_spacing_m: 25
  loops: 1
  dead_end_headings: 0
  stopes: 0
  collapses: 0
  rubble_per_100m: 0
simulator:
  ground_truth_rate_hz: 10
limits:
  duration_s: 360
plan:
  - undock: {distance_m: 3.0}
  - explore: {strategy: nearest_first, max_time_s: 360}
  - return_to_tether
  - dock
logging:
  plots: false
