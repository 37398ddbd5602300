description: "4-way signalised intersection with left-turn lanes: 3-lane approaches (through+right, through, left+U-turn), 2-lane exits, protected left phase; 50 km/h, 200 m arms"
# The connections fix the lane use so the left lane is dedicated, which is what makes
# netconvert add the protected left phase (--tls.left-green.time > 0).
inputs: {nodes: net.nod.xml, edges: net.edg.xml, connections: net.con.xml}
options: []
signalised: true
junction: C
approaches:
  north: {incoming: N2C, outgoing: C2N}
  east: {incoming: E2C, outgoing: C2E}
  south: {incoming: S2C, outgoing: C2S}
  west: {incoming: W2C, outgoing: C2W}
