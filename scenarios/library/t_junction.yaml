name: t_junction_straight
description: >
  Straight along the major road of a T-junction, behind traffic that turns left into the
  minor road and must stop in the lane to give way to oncoming cars (the classic setting
  of rear-end crashes behind a left-turner).
network: {library: t_junction}
ego: {entry: east, manoeuvre: straight}
traffic:
  approach_vph: 0
  flows:
    - {entry: east, exit: south, vehs_per_hour: 400}
    - {entry: east, exit: west, vehs_per_hour: 100}
    - {entry: west, exit: east, vehs_per_hour: 600}
    - {entry: west, exit: south, vehs_per_hour: 50}
    - {entry: south, exit: west, vehs_per_hour: 60}
    - {entry: south, exit: east, vehs_per_hour: 60}
driver: {profile: attentive}
duration_s: 120
