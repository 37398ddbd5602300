<!-- Ring nodes R* at radius 22 m where each arm meets the circulating road; outer nodes are the fringe. -->
<nodes>
    <node id="RE" x="22.00" y="0.00" type="priority"/>
    <node id="E" x="222.00" y="0.00" type="dead_end" fringe="outer"/>
    <node id="RN" x="0.00" y="22.00" type="priority"/>
    <node id="N" x="0.00" y="222.00" type="dead_end" fringe="outer"/>
    <node id="RW" x="-22.00" y="0.00" type="priority"/>
    <node id="W" x="-222.00" y="0.00" type="dead_end" fringe="outer"/>
    <node id="RS" x="0.00" y="-22.00" type="priority"/>
    <node id="S" x="0.00" y="-222.00" type="dead_end" fringe="outer"/>
</nodes>
