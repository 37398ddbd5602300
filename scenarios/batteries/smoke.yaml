name: smoke
description: A handful of short episodes for tests (one grid, one seeded random sweep).
seeds: [0]
sweeps:
  - base: ../library/four_way_signalised.yaml
    kind: grid
    manoeuvre: [left, right]
    profile: [distracted]
  - base: ../library/roundabout.yaml
    kind: random
    n: 2
    draw_seed: 7
    density: {low: 0.5, high: 1.5}
    weather: [clear, rain, night, low_sun]
    faults:
      - []
      - [{kind: can_dropout, onset_s: 5.0, duration_s: 2.0}]
