# The cave campaign mission: the default mission's plan in the ~600 m procedural flooded
# cave of worlds/cave_procedural.yaml (meandering passages 3-12 m across, three side
# branches, one loop, two chambers, 15-60 m deep). `minefish campaign
# missions/cave_procedural.yaml --seeds held-out:40` reseeds the cave for every run:
# forty different caves. Keys not given take their defaults (autonomy/mission.py).
name: cave-procedural
seed: 0                          # the run's seed (sensor noise, and the cave's); --seed

world:
  file: worlds/cave_procedural.yaml

vehicle:
  cruise_speed_mps: 0.4          # cave passages are irregular: slower than in a mine
  clearance_m: 0.8

limits:
  duration_s: 5400               # 1.5 h
  max_depth_m: 75                # the cave wanders down to ~60 m
  energy_reserve_fraction: 0.25

plan:
  - undock: {distance_m: 3.0}
  - explore:
      strategy: nearest_first
      max_distance_m: 2500
      max_time_s: 4800
      stop_when_no_frontier: true
  - return_to_tether: {relocalise: true}
  - dock: {tolerance_m: 0.5, max_attempts: 3}

logging:
  mcap: true
  ground_truth: true
  plots: true
