name: four_way_unsignalised_left
description: Left turn from a minor road with a stop sign across both streams of the major road.
network: {library: four_way_unsignalised}
ego: {entry: south, manoeuvre: left}
traffic:
  approach_vph: 60
  flows:
    # the major road (east-west) carries more traffic than the minor one
    - {entry: east, exit: west, vehs_per_hour: 300}
    - {entry: west, exit: east, vehs_per_hour: 300}
driver: {profile: attentive}
duration_s: 120
