name: dataset_default
description: >
  Training data for the trajectory predictor: every library intersection, the manoeuvres
  it offers (no U-turns), the four driver profiles and the four weathers, 3 seeds each
  (256 points x 3 seeds = 768 episodes). Cut every 0.2 s (the default dataset command in
  results/models/README.md), about 120 samples per episode: ~90k samples, of which the
  test split (20 % of the episodes) holds ~18-20k.
seeds: 3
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
