<!-- Central junction C at the origin; outer nodes are the network fringe (dead ends where vehicles enter and leave). radius = kerb corner radius in m. -->
<nodes>
    <node id="C" x="0.00" y="0.00" type="priority_stop" radius="8"/>
    <node id="N" x="0.00" y="200.00" type="dead_end" fringe="outer"/>
    <node id="E" x="200.00" y="0.00" type="dead_end" fringe="outer"/>
    <node id="S" x="0.00" y="-200.00" type="dead_end" fringe="outer"/>
    <node id="W" x="-200.00" y="0.00" type="dead_end" fringe="outer"/>
</nodes>
