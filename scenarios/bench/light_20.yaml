name: bench_light_20
description: Benchmark load, about 20 background road users at the 4-way signalised junction.
network: {library: four_way_signalised}
ego: {entry: south, manoeuvre: straight}
traffic: {approach_vph: 300, warmup_s: [150, 150]}
driver: {profile: attentive}
duration_s: 60
