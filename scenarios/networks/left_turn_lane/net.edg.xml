<!-- Each arm's centre line is offset 1.6 m (half a lane) to the left of inbound travel so that the two through lanes line up with the far side's two exit lanes and opposing left lanes face each other. -->
<edges>
    <edge id="N2C" from="N" to="C" priority="2" numLanes="3" speed="13.89" shape="1.60,200.00 1.60,0.00"/>
    <edge id="C2N" from="C" to="N" priority="2" numLanes="2" speed="13.89" shape="1.60,0.00 1.60,200.00"/>
    <edge id="E2C" from="E" to="C" priority="2" numLanes="3" speed="13.89" shape="200.00,-1.60 0.00,-1.60"/>
    <edge id="C2E" from="C" to="E" priority="2" numLanes="2" speed="13.89" shape="0.00,-1.60 200.00,-1.60"/>
    <edge id="S2C" from="S" to="C" priority="2" numLanes="3" speed="13.89" shape="-1.60,-200.00 -1.60,0.00"/>
    <edge id="C2S" from="C" to="S" priority="2" numLanes="2" speed="13.89" shape="-1.60,0.00 -1.60,-200.00"/>
    <edge id="W2C" from="W" to="C" priority="2" numLanes="3" speed="13.89" shape="-200.00,1.60 0.00,1.60"/>
    <edge id="C2W" from="C" to="W" priority="2" numLanes="2" speed="13.89" shape="0.00,1.60 -200.00,1.60"/>
</edges>
