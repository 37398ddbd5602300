description: "4-way signalised arterial crossing, two lanes each way, 50 km/h, 400 m arms"
inputs: {nodes: net.nod.xml, edges: net.edg.xml}
# Lefts from the inner lane get a permissive green ('g'); no dedicated turn lanes.
options: []
signalised: true
junction: C
approaches:
  north: {incoming: N2C, outgoing: C2N}
  east: {incoming: E2C, outgoing: C2E}
  south: {incoming: S2C, outgoing: C2S}
  west: {incoming: W2C, outgoing: C2W}
