name: bench_queues_70
description: >
  Benchmark load: about 70 background road users, as many as the single-lane 4-way
  signalised junction holds (long queues on three arms); the ego's own (south) arm is
  kept light so it can enter.
network: {library: four_way_signalised}
ego: {entry: south, manoeuvre: straight}
traffic:
  approach_vph: 0
  warmup_s: [150, 150]
  flows:
    - {entry: north, exit: south, vehs_per_hour: 500}
    - {entry: north, exit: east, vehs_per_hour: 200}
    - {entry: north, exit: west, vehs_per_hour: 200}
    - {entry: east, exit: west, vehs_per_hour: 500}
    - {entry: east, exit: north, vehs_per_hour: 200}
    - {entry: east, exit: south, vehs_per_hour: 200}
    - {entry: west, exit: east, vehs_per_hour: 500}
    - {entry: west, exit: north, vehs_per_hour: 200}
    - {entry: west, exit: south, vehs_per_hour: 200}
    - {entry: south, exit: north, vehs_per_hour: 150}
driver: {profile: attentive}
duration_s: 60
