name: bench_dense_100
description: >
  Benchmark load: about 100 background road users on the two-lane arterial crossing
  (platoons and queues on every arm).
network: {library: four_way_arterial}
ego: {entry: south, manoeuvre: straight}
traffic: {approach_vph: 900, warmup_s: [150, 150]}
driver: {profile: attentive}
duration_s: 60
