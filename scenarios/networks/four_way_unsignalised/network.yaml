description: "4-way priority junction: east-west major road, north-south minor roads with STOP signs; one lane each way, 50 km/h, 200 m arms"
inputs: {nodes: net.nod.xml, edges: net.edg.xml}
options: []
signalised: false
junction: C
approaches:
  north: {incoming: N2C, outgoing: C2N}
  east: {incoming: E2C, outgoing: C2E}
  south: {incoming: S2C, outgoing: C2S}
  west: {incoming: W2C, outgoing: C2W}
