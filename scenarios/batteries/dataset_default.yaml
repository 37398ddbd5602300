name: dataset_default
description: >
  Training data for the trajectory predictor: every library intersection, the manoeuvres
  it offers (no U-turns), the four driver profiles and the four weathers, 9 seeds each
  (256 points x 9 seeds = 2304 episodes; at the measured ~50 samples per episode cut
  every 0.5 s, about 115k samples).
seeds: 9
# Paired mode (driver-only and assisted with the same seed) is the battery default;
# `testbed dataset` runs driver-only whatever this says.
paired: true
sweeps:
  - base: ../library/four_way_signalised.yaml
    manoeuvre: [left, straight, right]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
  - base: ../library/four_way_unsignalised.yaml
    manoeuvre: [left, straight, right]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
  - base: ../library/left_turn_lane.yaml
    manoeuvre: [left, straight, right]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
  - base: ../library/roundabout.yaml
    manoeuvre: [left, straight, right]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
  # The T-junction's stem is the south arm: from the east the ego goes straight or
  # turns left into it; from the stem it turns left or right.
  - base: ../library/t_junction.yaml
    entry: [east]
    manoeuvre: [left, straight]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
  - base: ../library/t_junction.yaml
    entry: [south]
    manoeuvre: [left, right]
    profile: [attentive, distracted, aggressive, impaired]
    weather: [clear, rain, night, low_sun]
