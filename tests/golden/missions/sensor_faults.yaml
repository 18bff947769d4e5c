# Golden log 3: injected sensor faults (the simulator's fault models, as in
# missions/sim/faulty_sensors.yaml): horizontal-sonar dropouts and stray echoes, IMU
# and pressure spikes, the odd NaN pressure, and a 20 s outage of the horizontal sonar
# from 45 s, long enough for the guard's sensor timeout to send the vehicle home.
# Another seed of the short-loop mine; 360 s of sim time; ground truth at 10 Hz.
name: golden-sensor-faults
seed: 3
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
  sensors:
    horizontal_sonar:
      dropout_probability: 0.1
      spurious_probability: 0.02
      faults:
        outages: [[45, 65]]
    imu:
      faults:
        spike_probability: 0.001
        spike_magnitude: 5.0
    pressure:
      faults:
        spike_probability: 0.005
        spike_magnitude: 5000.0
        nan_probability: 0.001
limits:
  duration_s: 360
  sensor_timeout_s: 5.0
plan:
  - undock: {distance_m: 3.0}
  - explore: {strategy: nearest_first, max_time_s: 360}
  - return_to_tether
  - dock
logging:
  plots: false
