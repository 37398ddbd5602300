<?xml version="1.0" encoding="UTF-8"?>

<!-- library network 'four_way_unsignalised', built by Eclipse SUMO netconvert 1.28.0 -->

<net version="1.20" junctionCornerDetail="8" junctionLinkDetail="8" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="-200.00,-200.00,200.00,200.00" origBoundary="-200.00,-200.00,200.00,200.00" projParameter="!"/>

    <edge id=":C_0" function="internal">
        <lane id=":C_0_0" index="0" speed="8.35" length="15.55" width="3.20" shape="-1.60,11.20 -1.80,8.65 -2.38,6.50 -3.36,4.73 -4.73,3.36 -6.50,2.38 -8.65,1.80 -11.20,1.60"/>
    </edge>
    <edge id=":C_1" function="internal">
        <lane id=":C_1_0" index="0" speed="13.89" length="22.40" width="3.20" shape="-1.60,11.20 -1.60,-11.20"/>
    </edge>
    <edge id=":C_2" function="internal">
        <lane id=":C_2_0" index="0" speed="9.57" length="20.73" width="3.20" shape="-1.60,11.20 -1.34,7.80 -0.56,4.93 0.75,2.58 2.58,0.75 4.93,-0.56 7.80,-1.34 11.20,-1.60"/>
    </edge>
    <edge id=":C_3" function="internal">
        <lane id=":C_3_0" index="0" speed="3.66" length="4.71" width="3.20" shape="-1.60,11.20 -1.14,10.42 -0.69,9.89 -0.23,9.63 0.23,9.63 0.69,9.89 1.14,10.42 1.60,11.20"/>
    </edge>
    <edge id=":C_4" function="internal">
        <lane id=":C_4_0" index="0" speed="8.35" length="15.55" width="3.20" shape="11.20,1.60 8.65,1.80 6.50,2.38 4.73,3.36 3.36,4.73 2.38,6.50 1.80,8.65 1.60,11.20"/>
    </edge>
    <edge id=":C_5" function="internal">
        <lane id=":C_5_0" index="0" speed="13.89" length="22.40" width="3.20" shape="11.20,1.60 -11.20,1.60"/>
    </edge>
    <edge id=":C_6" function="internal">
        <lane id=":C_6_0" index="0" speed="9.57" length="5.02" width="3.20" shape="11.20,1.60 7.80,1.34 6.24,0.91"/>
    </edge>
    <edge id=":C_7" function="internal">
        <lane id=":C_7_0" index="0" speed="3.66" length="1.40" width="3.20" shape="11.20,1.60 10.42,1.14 10.04,0.82"/>
    </edge>
    <edge id=":C_16" function="internal">
        <lane id=":C_16_0" index="0" speed="9.57" length="15.71" width="3.20" shape="6.24,0.91 4.93,0.56 2.58,-0.75 0.75,-2.58 -0.56,-4.93 -1.34,-7.80 -1.60,-11.20"/>
    </edge>
    <edge id=":C_17" function="internal">
        <lane id=":C_17_0" index="0" speed="3.66" length="3.31" width="3.20" shape="10.04,0.82 9.89,0.69 9.63,0.23 9.63,-0.23 9.89,-0.69 10.42,-1.14 11.20,-1.60"/>
    </edge>
    <edge id=":C_8" function="internal">
        <lane id=":C_8_0" index="0" speed="8.35" length="15.55" width="3.20" shape="1.60,-11.20 1.80,-8.65 2.38,-6.50 3.36,-4.73 4.73,-3.36 6.50,-2.38 8.65,-1.80 11.20,-1.60"/>
    </edge>
    <edge id=":C_9" function="internal">
        <lane id=":C_9_0" index="0" speed="13.89" length="22.40" width="3.20" shape="1.60,-11.20 1.60,11.20"/>
    </edge>
    <edge id=":C_10" function="internal">
        <lane id=":C_10_0" index="0" speed="9.57" length="20.73" width="3.20" shape="1.60,-11.20 1.34,-7.80 0.56,-4.93 -0.75,-2.58 -2.58,-0.75 -4.93,0.56 -7.80,1.34 -11.20,1.60"/>
    </edge>
    <edge id=":C_11" function="internal">
        <lane id=":C_11_0" index="0" speed="3.66" length="4.71" width="3.20" shape="1.60,-11.20 1.14,-10.42 0.69,-9.89 0.23,-9.63 -0.23,-9.63 -0.69,-9.89 -1.14,-10.42 -1.60,-11.20"/>
    </edge>
    <edge id=":C_12" function="internal">
        <lane id=":C_12_0" index="0" speed="8.35" length="15.55" width="3.20" shape="-11.20,-1.60 -8.65,-1.80 -6.50,-2.38 -4.73,-3.36 -3.36,-4.73 -2.38,-6.50 -1.80,-8.65 -1.60,-11.20"/>
    </edge>
    <edge id=":C_13" function="internal">
        <lane id=":C_13_0" index="0" speed="13.89" length="22.40" width="3.20" shape="-11.20,-1.60 11.20,-1.60"/>
    </edge>
    <edge id=":C_14" function="internal">
        <lane id=":C_14_0" index="0" speed="9.57" length="5.02" width="3.20" shape="-11.20,-1.60 -7.80,-1.34 -6.24,-0.91"/>
    </edge>
    <edge id=":C_15" function="internal">
        <lane id=":C_15_0" index="0" speed="3.66" length="1.40" width="3.20" shape="-11.20,-1.60 -10.42,-1.14 -10.04,-0.82"/>
    </edge>
    <edge id=":C_18" function="internal">
        <lane id=":C_18_0" index="0" speed="9.57" length="15.71" width="3.20" shape="-6.24,-0.91 -4.93,-0.56 -2.58,0.75 -0.75,2.58 0.56,4.93 1.34,7.80 1.60,11.20"/>
    </edge>
    <edge id=":C_19" function="internal">
        <lane id=":C_19_0" index="0" speed="3.66" length="3.31" width="3.20" shape="-10.04,-0.82 -9.89,-0.69 -9.63,-0.23 -9.63,0.23 -9.89,0.69 -10.42,1.14 -11.20,1.60"/>
    </edge>

    <edge id="C2E" from="C" to="E" priority="3">
        <lane id="C2E_0" index="0" speed="13.89" length="188.80" width="3.20" shape="11.20,-1.60 200.00,-1.60"/>
    </edge>
    <edge id="C2N" from="C" to="N" priority="1">
        <lane id="C2N_0" index="0" speed="13.89" length="188.80" width="3.20" shape="1.60,11.20 1.60,200.00"/>
    </edge>
    <edge id="C2S" from="C" to="S" priority="1">
        <lane id="C2S_0" index="0" speed="13.89" length="188.80" width="3.20" shape="-1.60,-11.20 -1.60,-200.00"/>
    </edge>
    <edge id="C2W" from="C" to="W" priority="3">
        <lane id="C2W_0" index="0" speed="13.89" length="188.80" width="3.20" shape="-11.20,1.60 -200.00,1.60"/>
    </edge>
    <edge id="E2C" from="E" to="C" priority="3">
        <lane id="E2C_0" index="0" speed="13.89" length="188.80" width="3.20" shape="200.00,1.60 11.20,1.60"/>
    </edge>
    <edge id="N2C" from="N" to="C" priority="1">
        <lane id="N2C_0" index="0" speed="13.89" length="188.80" width="3.20" shape="-1.60,200.00 -1.60,11.20"/>
    </edge>
    <edge id="S2C" from="S" to="C" priority="1">
        <lane id="S2C_0" index="0" speed="13.89" length="188.80" width="3.20" shape="1.60,-200.00 1.60,-11.20"/>
    </edge>
    <edge id="W2C" from="W" to="C" priority="3">
        <lane id="W2C_0" index="0" speed="13.89" length="188.80" width="3.20" shape="-200.00,-1.60 -11.20,-1.60"/>
    </edge>

    <junction id="C" type="priority_stop" x="0.00" y="0.00" incLanes="N2C_0 E2C_0 S2C_0 W2C_0" intLanes=":C_0_0" shape="-3.20,11.20 3.20,11.20 3.60,8.04 4.09,6.76 4.78,5.67 5.67,4.78 6.76,4.09 8.04,3.60 9.52,3.30 11.20,3.20 11.20,-3.20 8.04,-3.60 6.76,-4.09 5.67,-4.78 4.78,-5.67 4.09,-6.76 3.60,-8.04 3.30,-9.52 3.20,-11.20 -3.20,-11.20 -3.60,-8.04 -4.09,-6.76 -4.78,-5.67 -5.67,-4.78 -6.76,-4.09 -8.04,-3.60 -9.52,-3.30 -11.20,-3.20 -11.20,3.20 -8.04,3.60 -6.76,4.09 -5.67,4.78 -4.78,5.67 -4.09,6.76 -3.60,8.04 -3.30,9.52" radius="8.00">
        <request index="0"  response="0000000000100000" foes="1000010000100000" cont="0"/>
        <request index="1"  response="0111000001100000" foes="0111110001100000" cont="0"/>
        <request index="2"  response="0110001101100000" foes="0110001111100000" cont="0"/>
        <request index="3"  response="0100001000010000" foes="0100001000010000" cont="0"/>
        <request index="4"  response="0000000000000000" foes="0100001000001000" cont="0"/>
        <request index="5"  response="0000000000000000" foes="1100011000000111" cont="0"/>
        <request index="6"  response="0011000000000000" foes="0011111000000110" cont="1"/>
        <request index="7"  response="0010000100000100" foes="0010000100000100" cont="1"/>
        <request index="8"  response="0010000000000000" foes="0010000010000100" cont="0"/>
        <request index="9"  response="0110000001110000" foes="0110000001111100" cont="0"/>
        <request index="10" response="0110000001100011" foes="1110000001100011" cont="0"/>
        <request index="11" response="0001000001000010" foes="0001000001000010" cont="0"/>
        <request index="12" response="0000000000000000" foes="0000100001000010" cont="0"/>
        <request index="13" response="0000000000000000" foes="0000011111000110" cont="0"/>
        <request index="14" response="0000000000110000" foes="0000011000111110" cont="1"/>
        <request index="15" response="0000010000100001" foes="0000010000100001" cont="1"/>
    </junction>
    <junction id="E" type="dead_end" x="200.00" y="0.00" incLanes="C2E_0" intLanes="" shape="200.00,0.00 200.00,-3.20 200.00,0.00" fringe="outer"/>
    <junction id="N" type="dead_end" x="0.00" y="200.00" incLanes="C2N_0" intLanes="" shape="0.00,200.00 3.20,200.00 0.00,200.00" fringe="outer"/>
    <junction id="S" type="dead_end" x="0.00" y="-200.00" incLanes="C2S_0" intLanes="" shape="0.00,-200.00 -3.20,-200.00 0.00,-200.00" fringe="outer"/>
    <junction id="W" type="dead_end" x="-200.00" y="0.00" incLanes="C2W_0" intLanes="" shape="-200.00,0.00 -200.00,3.20 -200.00,0.00" fringe="outer"/>

    <junction id=":C_16_0" type="internal" x="6.24" y="0.91" incLanes=":C_6_0 W2C_0" intLanes=":C_1_0 :C_2_0 :C_9_0 :C_10_0 :C_11_0 :C_12_0 :C_13_0"/>
    <junction id=":C_17_0" type="internal" x="10.04" y="0.82" incLanes=":C_7_0 N2C_0 S2C_0 W2C_0" intLanes=":C_2_0 :C_8_0 :C_13_0"/>
    <junction id=":C_18_0" type="internal" x="-6.24" y="-0.91" incLanes=":C_14_0 E2C_0" intLanes=":C_1_0 :C_2_0 :C_3_0 :C_4_0 :C_5_0 :C_9_0 :C_10_0"/>
    <junction id=":C_19_0" type="internal" x="-10.04" y="-0.82" incLanes=":C_15_0 E2C_0 N2C_0 S2C_0" intLanes=":C_0_0 :C_5_0 :C_10_0"/>

    <connection from="E2C" to="C2N" fromLane="0" toLane="0" via=":C_4_0" dir="r" state="M"/>
    <connection from="E2C" to="C2W" fromLane="0" toLane="0" via=":C_5_0" dir="s" state="M"/>
    <connection from="E2C" to="C2S" fromLane="0" toLane="0" via=":C_6_0" dir="l" state="m"/>
    <connection from="E2C" to="C2E" fromLane="0" toLane="0" via=":C_7_0" dir="t" state="m"/>
    <connection from="N2C" to="C2W" fromLane="0" toLane="0" via=":C_0_0" dir="r" state="s"/>
    <connection from="N2C" to="C2S" fromLane="0" toLane="0" via=":C_1_0" dir="s" state="s"/>
    <connection from="N2C" to="C2E" fromLane="0" toLane="0" via=":C_2_0" dir="l" state="s"/>
    <connection from="N2C" to="C2N" fromLane="0" toLane="0" via=":C_3_0" dir="t" state="s"/>
    <connection from="S2C" to="C2E" fromLane="0" toLane="0" via=":C_8_0" dir="r" state="s"/>
    <connection from="S2C" to="C2N" fromLane="0" toLane="0" via=":C_9_0" dir="s" state="s"/>
    <connection from="S2C" to="C2W" fromLane="0" toLane="0" via=":C_10_0" dir="l" state="s"/>
    <connection from="S2C" to="C2S" fromLane="0" toLane="0" via=":C_11_0" dir="t" state="s"/>
    <connection from="W2C" to="C2S" fromLane="0" toLane="0" via=":C_12_0" dir="r" state="M"/>
    <connection from="W2C" to="C2E" fromLane="0" toLane="0" via=":C_13_0" dir="s" state="M"/>
    <connection from="W2C" to="C2N" fromLane="0" toLane="0" via=":C_14_0" dir="l" state="m"/>
    <connection from="W2C" to="C2W" fromLane="0" toLane="0" via=":C_15_0" dir="t" state="m"/>

    <connection from=":C_0" to="C2W" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":C_1" to="C2S" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_2" to="C2E" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":C_3" to="C2N" fromLane="0" toLane="0" dir="t" state="M"/>
    <connection from=":C_4" to="C2N" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":C_5" to="C2W" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_6" to="C2S" fromLane="0" toLane="0" via=":C_16_0" dir="l" state="m"/>
    <connection from=":C_16" to="C2S" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":C_7" to="C2E" fromLane="0" toLane="0" via=":C_17_0" dir="t" state="m"/>
    <connection from=":C_17" to="C2E" fromLane="0" toLane="0" dir="t" state="M"/>
    <connection from=":C_8" to="C2E" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":C_9" to="C2N" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_10" to="C2W" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":C_11" to="C2S" fromLane="0" toLane="0" dir="t" state="M"/>
    <connection from=":C_12" to="C2S" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":C_13" to="C2E" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_14" to="C2N" fromLane="0" toLane="0" via=":C_18_0" dir="l" state="m"/>
    <connection from=":C_18" to="C2N" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":C_15" to="C2W" fromLane="0" toLane="0" via=":C_19_0" dir="t" state="m"/>
    <connection from=":C_19" to="C2W" fromLane="0" toLane="0" dir="t" state="M"/>

</net>
