# A real underwater cave: Bistrac (Croatia), 281 m of diver-surveyed passage 44-65 m
# deep with full LRUD at every station (worlds/cave_bistrac.yaml, survey CC BY 4.0 from
# the Slovenian Cave Survey, see data/sics/). Small, so it loads in a couple of seconds;
# for a larger cave with loops use worlds/cave_suhadolca.yaml (~2.2 km).
# Keys not given take their defaults (autonomy/mission.py).
name: cave-survey-bistrac
seed: 0

world:
  file: worlds/cave_bistrac.yaml

vehicle:
  cruise_speed_mps: 0.4          # cave passages are irregular: slower than in a mine
  clearance_m: 0.8

limits:
  duration_s: 2400
  max_depth_m: 75                # the survey's deepest station is ~65 m
  energy_reserve_fraction: 0.3   # at this depth, keep a larger reserve

plan:
  - undock: {distance_m: 2.0}
  - explore:
      strategy: depth_first      # one main passage: follow it to its end
      max_distance_m: 600
      max_time_s: 1500
  - return_to_tether: {relocalise: true}
  - dock: {tolerance_m: 0.5, max_attempts: 3}

logging:
  sonar: true
  plots: true
