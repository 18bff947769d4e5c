# A short smoke mission (about fifteen minutes of sim time, about a minute of wall
# time): a tiny single-level mine (240 m) whose one loop leaves a junction and comes back to it, explored completely, then home and
# dock. The default test suite runs it end to end.
name: short-loop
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
limits:
  duration_s: 2400
plan:
  - undock: {distance_m: 3.0}
  - explore: {strategy: nearest_first, max_time_s: 2000}
  - return_to_tether
  - dock
