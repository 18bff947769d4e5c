# Two mine levels 20 m apart joined by a ramp, ~1.2 km of drifts: explore depth first
# (follow a drift to its end before backtracking) and use the bigger budget the larger
# mine needs. Keys not given here take their defaults (autonomy/mission.py).
name: mine-two-levels
seed: 0

world:
  file: worlds/mine_two_levels.yaml

limits:
  duration_s: 5400               # 90 min hard limit
  max_depth_m: 80                # the lower level is ~50 m deep: never go much below it

plan:
  - undock                       # a step with no settings: all defaults (3 m)
  - explore:
      strategy: depth_first
      max_distance_m: 1800
      max_time_s: 4000
  - return_to_tether
  - dock
