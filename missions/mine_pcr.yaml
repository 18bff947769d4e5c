# A real mine: the walls come from a handheld-LiDAR scan (~300 m main drift, cross-cuts,
# dead-end stubs, one loop), flooded with its western entry 60 m deep (see
# worlds/mine_pcr.yaml and data/mine_pcr/). Narrow stubs: keep a bit more clearance and
# go slower. Keys not given take their defaults (autonomy/mission.py).
name: mine-pcr
seed: 0

world:
  file: worlds/mine_pcr.yaml

vehicle:
  cruise_speed_mps: 0.4
  clearance_m: 0.8

limits:
  duration_s: 3600
  max_depth_m: 120               # the drifts climb from the entry: deeper means trouble

plan:
  - undock: {distance_m: 2.0}
  - explore:
      strategy: nearest_first
      max_distance_m: 800
      max_time_s: 2400
  - return_to_tether: {relocalise: true}
  - dock: {tolerance_m: 0.5, max_attempts: 3}
