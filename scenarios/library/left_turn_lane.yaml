name: left_turn_lane_left
description: Left turn from a dedicated left-turn lane with a protected left phase.
network: {library: left_turn_lane}
ego: {entry: south, manoeuvre: left}
traffic: {approach_vph: 700}
driver: {profile: attentive}
duration_s: 120
