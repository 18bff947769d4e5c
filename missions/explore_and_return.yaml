# The default mission (`minefish run` with no file): undock from the tether in a
# small procedural mine, explore it (up to 3 km of travel or 80 min), come home, dock.
# missions/campaign_mines.yaml is the same mission in the larger mine_small.yaml world.
# Every key below is at its default unless the comment says otherwise; the schema and
# all defaults are in autonomy/mission.py. Paths are relative to this file.
name: explore-and-return
seed: 0                          # the run's seed (sensor noise...); --seed overrides it

world:
  file: worlds/mine_loop.yaml    # 460 m single-level mine with one loop
                                 # (or write a world spec inline here, with kind:)

# simulator:                     # default: every simulator setting at its default;
#   file: sim/faulty_sensors.yaml  # or a simulator config file, or inline fields

vehicle:                         # what the autonomy assumes about the vehicle
  cruise_speed_mps: 0.5          # transit speed, (0, 1.5]
  clearance_m: 0.6               # smallest clearance to the walls the controller keeps
  energy_wh: 300                 # battery capacity
  hotel_power_w: 15              # electronics and sonars, always on
  propulsion_power_w: 60         # propulsion at full surge demand (about |demand|^3)

limits:                          # crossing one (or about to) sends the vehicle home
  duration_s: 5400               # hard mission time limit (1.5 h)
  max_depth_m: null              # no depth limit
  energy_reserve_fraction: 0.2   # a fifth of the battery must remain at docking
  return_margin: 1.3             # factor on the estimated time/energy of the way home
  sensor_timeout_s: 5.0          # a sensor silent this long triggers the return

plan:                            # order: undock, explore, return_to_tether, dock
  - undock: {distance_m: 3.0}    # back off the tether 3 m
  - explore:
      strategy: nearest_first    # nearest_first | depth_first | breadth_first
      max_distance_m: 3000       # stop exploring after 3 km of travel (default: no limit)
      max_time_s: 4800           # ... or after 80 min (default: no limit)
      stop_when_no_frontier: true
  - return_to_tether: {relocalise: true}   # relocalise on the way (place recognition)
  - dock: {tolerance_m: 0.5, max_attempts: 3}

logging:
  mcap: true                     # the run as MCAP
  sonar: true                    # raw sonar messages (the bulk of the log)
  ground_truth: true             # ground-truth trajectory, for evaluation
  plots: true                    # map.png
