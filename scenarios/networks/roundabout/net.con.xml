<!-- Lane use: entry lane i -> ring lane i; ring lane i continues on ring lane i or leaves into exit lane i (an inner-lane exit yields to outer-lane circulating traffic), so no lane change is needed on the short ring edges. -->
<connections>
    <connection from="E2RE" to="RE2RN" fromLane="0" toLane="0"/>
    <connection from="E2RE" to="RE2RN" fromLane="1" toLane="1"/>
    <connection from="RS2RE" to="RE2RN" fromLane="0" toLane="0"/>
    <connection from="RS2RE" to="RE2E" fromLane="0" toLane="0"/>
    <connection from="RS2RE" to="RE2RN" fromLane="1" toLane="1"/>
    <connection from="RS2RE" to="RE2E" fromLane="1" toLane="1"/>
    <connection from="N2RN" to="RN2RW" fromLane="0" toLane="0"/>
    <connection from="N2RN" to="RN2RW" fromLane="1" toLane="1"/>
    <connection from="RE2RN" to="RN2RW" fromLane="0" toLane="0"/>
    <connection from="RE2RN" to="RN2N" fromLane="0" toLane="0"/>
    <connection from="RE2RN" to="RN2RW" fromLane="1" toLane="1"/>
    <connection from="RE2RN" to="RN2N" fromLane="1" toLane="1"/>
    <connection from="W2RW" to="RW2RS" fromLane="0" toLane="0"/>
    <connection from="W2RW" to="RW2RS" fromLane="1" toLane="1"/>
    <connection from="RN2RW" to="RW2RS" fromLane="0" toLane="0"/>
    <connection from="RN2RW" to="RW2W" fromLane="0" toLane="0"/>
    <connection from="RN2RW" to="RW2RS" fromLane="1" toLane="1"/>
    <connection from="RN2RW" to="RW2W" fromLane="1" toLane="1"/>
    <connection from="S2RS" to="RS2RE" fromLane="0" toLane="0"/>
    <connection from="S2RS" to="RS2RE" fromLane="1" toLane="1"/>
    <connection from="RW2RS" to="RS2RE" fromLane="0" toLane="0"/>
    <connection from="RW2RS" to="RS2S" fromLane="0" toLane="0"/>
    <connection from="RW2RS" to="RS2RE" fromLane="1" toLane="1"/>
    <connection from="RW2RS" to="RS2S" fromLane="1" toLane="1"/>
</connections>
