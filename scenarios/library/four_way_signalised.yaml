name: four_way_signalised_left
description: Left turn across oncoming traffic at a fixed-time signal (permissive left).
network: {library: four_way_signalised}
ego: {entry: south, manoeuvre: left}
traffic: {approach_vph: 250}
driver: {profile: attentive}
duration_s: 120
