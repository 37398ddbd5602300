name: t_junction_left
description: Left turn from the minor stem of a T-junction across both major-road streams.
network: {library: t_junction}
ego: {entry: south, manoeuvre: left}
traffic:
  approach_vph: 100
  flows:
    - {entry: east, exit: west, vehs_per_hour: 300}
    - {entry: west, exit: east, vehs_per_hour: 300}
driver: {profile: attentive}
duration_s: 120
