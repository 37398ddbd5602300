name: t_junction_left
description: Left turn from the minor stem of a T-junction across both major-road streams.
network: {library: t_junction}
ego: {entry: south, manoeuvre: left}
traffic:
  approach_vph: 150
  flows:
    - {entry: east, exit: west, vehs_per_hour: 250}
    - {entry: west, exit: east, vehs_per_hour: 250}
driver: {profile: attentive}
duration_s: 90
