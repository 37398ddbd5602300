description: "T-junction: west-east major through road, south minor stem that yields; one lane each way, 50 km/h, 200 m arms"
inputs: {nodes: net.nod.xml, edges: net.edg.xml}
options: []
signalised: false
junction: C
approaches:
  west: {incoming: W2C, outgoing: C2W}
  east: {incoming: E2C, outgoing: C2E}
  south: {incoming: S2C, outgoing: C2S}
