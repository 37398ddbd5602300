name: roundabout_left
description: Two-lane roundabout, entering from the south and leaving to the west (three quarters round).
network: {library: roundabout}
ego: {entry: south, manoeuvre: left}
traffic: {approach_vph: 250}
driver: {profile: attentive}
duration_s: 120
