# Golden log 2: the real LiDAR mine (missions/mine_pcr.yaml, walls from
# missions/data/mine_pcr/), cut to 320 s of sim time. Ground truth at 10 Hz.
name: golden-point-cloud
seed: 0
world:
  file: ../../../missions/worlds/mine_pcr.yaml
simulator:
  ground_truth_rate_hz: 10
vehicle:
  cruise_speed_mps: 0.4
  clearance_m: 0.8
limits:
  duration_s: 320
  max_depth_m: 120
plan:
  - undock: {distance_m: 2.0}
  - explore: {strategy: nearest_first, max_distance_m: 800, max_time_s: 320}
  - return_to_tether: {relocalise: true}
  - dock: {tolerance_m: 0.5, max_attempts: 3}
logging:
  plots: false
