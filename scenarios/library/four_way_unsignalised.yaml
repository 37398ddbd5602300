name: four_way_unsignalised_straight
description: Straight across a major road from a minor road with a stop sign.
network: {library: four_way_unsignalised}
ego: {entry: south, manoeuvre: straight}
traffic:
  approach_vph: 200
  flows:
    # the major road (east-west) carries more traffic than the minor one
    - {entry: east, exit: west, vehs_per_hour: 250}
    - {entry: west, exit: east, vehs_per_hour: 250}
driver: {profile: attentive}
duration_s: 90
