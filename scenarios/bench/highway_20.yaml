name: bench_highway_20
description: Benchmark load on highway-env's intersection, about 20 background road users.
backend: highway
network: {library: four_way_unsignalised}
ego: {entry: south, manoeuvre: straight}
traffic: {approach_vph: 400, warmup_s: [40, 40]}
driver: {profile: attentive}
duration_s: 60
