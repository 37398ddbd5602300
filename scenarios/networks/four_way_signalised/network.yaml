description: "4-way signalised intersection, one lane each way, 50 km/h, 200 m arms"
inputs: {nodes: net.nod.xml, edges: net.edg.xml}
# No protected left phase: without a dedicated left lane netconvert gives lefts a
# permissive green ('g', yield to oncoming) in the through phase.
options: []
signalised: true
junction: C
approaches:
  north: {incoming: N2C, outgoing: C2N}
  east: {incoming: E2C, outgoing: C2E}
  south: {incoming: S2C, outgoing: C2S}
  west: {incoming: W2C, outgoing: C2W}
