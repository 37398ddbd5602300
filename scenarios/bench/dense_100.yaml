name: bench_dense_100
description: Benchmark load, about 100 background road users at the multi-lane signalised junction.
network: {library: left_turn_lane}
ego: {entry: south, manoeuvre: straight}
traffic: {approach_vph: 1100, warmup_s: [150, 150]}
driver: {profile: attentive}
duration_s: 60
