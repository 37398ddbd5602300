name: four_way_unsignalised_straight
description: Straight across a major road from a minor road with a stop sign.
network: {library: four_way_unsignalised}
ego: {entry: south, manoeuvre: straight}
traffic:
  approach_vph: 100
  flows:
    # the major road (east-west) carries more traffic than the minor one
    - {entry: east, exit: west, vehs_per_hour: 300}
    - {entry: west, exit: east, vehs_per_hour: 300}
driver: {profile: attentive}
duration_s: 120
