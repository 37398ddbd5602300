description: "Two-lane roundabout (lane centres at 20.4 m and 23.6 m radius, 30 km/h), four arms with two-lane entries and exits, 50 km/h, 200 m arms"
# The connections make it a "spiral" roundabout: both ring lanes lead to every exit.
inputs: {nodes: net.nod.xml, edges: net.edg.xml, connections: net.con.xml}
options: []
signalised: false
# The ring nodes, each where one arm meets the circulating road.
junctions: [RE, RN, RW, RS]
approaches:
  north: {incoming: N2RN, outgoing: RN2N}
  east: {incoming: E2RE, outgoing: RE2E}
  south: {incoming: S2RS, outgoing: RS2S}
  west: {incoming: W2RW, outgoing: RW2W}
