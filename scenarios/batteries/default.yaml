name: default
description: >
  The main job: every library intersection with each of the four driver profiles, paired
  (driver-only and assisted from the same seed) with the shipped predictor model, one
  seed, clear weather; plus the 4-way unsignalised junction on highway-env. 22 jobs,
  44 episodes: about 5 minutes with --workers 2 on 2 cores.
seeds: [0]
paired: true
model: ../../results/models/default.pt
sweeps:
  - base: ../library/four_way_signalised.yaml
    profile: [attentive, distracted, aggressive, impaired]
  - base: ../library/four_way_unsignalised.yaml
    profile: [attentive, distracted, aggressive, impaired]
  - base: ../library/left_turn_lane.yaml
    profile: [attentive, distracted, aggressive, impaired]
  - base: ../library/roundabout.yaml
    profile: [attentive, distracted, aggressive, impaired]
  - base: ../library/t_junction.yaml
    profile: [attentive, distracted, aggressive, impaired]
  # The same 4-way junction on the second backend.
  - base: ../library/four_way_unsignalised.yaml
    backend: [highway]
    profile: [attentive, distracted]
