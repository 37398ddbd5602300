<!-- 4-way signalised arterial crossing: two lanes each way, 400 m arms (the benchmark
     network: room for about 100 road users in queues and platoons). -->
<nodes>
    <node id="C" x="0.00" y="0.00" type="traffic_light" radius="10"/>
    <node id="N" x="0.00" y="400.00" type="dead_end" fringe="outer"/>
    <node id="E" x="400.00" y="0.00" type="dead_end" fringe="outer"/>
    <node id="S" x="0.00" y="-400.00" type="dead_end" fringe="outer"/>
    <node id="W" x="-400.00" y="0.00" type="dead_end" fringe="outer"/>
</nodes>
