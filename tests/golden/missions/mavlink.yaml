# Golden log 4: the short-loop mine over MAVLink (`minefish hil run --spawn-sim`, the
# simulator in its own process, lockstep), cut to 280 s of sim time: undock, a short
# exploration, home, dock. What the autonomy received through the link (float32 fields,
# the dialect's quantisation) is what the log holds and what the replay gives back.
name: golden-mavlink
seed: 1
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
  duration_s: 280
plan:
  - undock: {distance_m: 3.0}
  - explore: {strategy: nearest_first, max_time_s: 280}
  - return_to_tether
  - dock
logging:
  plots: false
