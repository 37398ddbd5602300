name: regression
description: >
  CI's intervention-rate regression battery (tests/test_regression_baseline.py against
  results/baselines/regression.json): the distracted driver at every library
  intersection, two seeds, paired, with the shipped predictor model. 10 jobs, 20
  episodes: about two minutes with --workers 2 on 2 cores.
seeds: [0, 1]
paired: true
model: ../../results/models/default.pt
sweeps:
  - base: ../library/four_way_signalised.yaml
    profile: [distracted]
  - base: ../library/four_way_unsignalised.yaml
    profile: [distracted]
  - base: ../library/left_turn_lane.yaml
    profile: [distracted]
  - base: ../library/roundabout.yaml
    profile: [distracted]
  - base: ../library/t_junction.yaml
    profile: [distracted]
