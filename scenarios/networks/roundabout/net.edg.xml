<!-- Circulating edges are centred (spreadType=center) on a 22 m circle, so their two lanes run at 20.4 m and 23.6 m radius, anticlockwise (right-hand traffic). -->
<edges>
    <edge id="RE2RN" from="RE" to="RN" priority="3" numLanes="2" speed="8.33" spreadType="center" shape="22.00,0.00 21.92,1.92 21.67,3.82 21.25,5.69 20.67,7.52 19.94,9.30 19.05,11.00 18.02,12.62 16.85,14.14 15.56,15.56 14.14,16.85 12.62,18.02 11.00,19.05 9.30,19.94 7.52,20.67 5.69,21.25 3.82,21.67 1.92,21.92 0.00,22.00"/>
    <edge id="RN2RW" from="RN" to="RW" priority="3" numLanes="2" speed="8.33" spreadType="center" shape="0.00,22.00 -1.92,21.92 -3.82,21.67 -5.69,21.25 -7.52,20.67 -9.30,19.94 -11.00,19.05 -12.62,18.02 -14.14,16.85 -15.56,15.56 -16.85,14.14 -18.02,12.62 -19.05,11.00 -19.94,9.30 -20.67,7.52 -21.25,5.69 -21.67,3.82 -21.92,1.92 -22.00,0.00"/>
    <edge id="RW2RS" from="RW" to="RS" priority="3" numLanes="2" speed="8.33" spreadType="center" shape="-22.00,0.00 -21.92,-1.92 -21.67,-3.82 -21.25,-5.69 -20.67,-7.52 -19.94,-9.30 -19.05,-11.00 -18.02,-12.62 -16.85,-14.14 -15.56,-15.56 -14.14,-16.85 -12.62,-18.02 -11.00,-19.05 -9.30,-19.94 -7.52,-20.67 -5.69,-21.25 -3.82,-21.67 -1.92,-21.92 0.00,-22.00"/>
    <edge id="RS2RE" from="RS" to="RE" priority="3" numLanes="2" speed="8.33" spreadType="center" shape="0.00,-22.00 1.92,-21.92 3.82,-21.67 5.69,-21.25 7.52,-20.67 9.30,-19.94 11.00,-19.05 12.62,-18.02 14.14,-16.85 15.56,-15.56 16.85,-14.14 18.02,-12.62 19.05,-11.00 19.94,-9.30 20.67,-7.52 21.25,-5.69 21.67,-3.82 21.92,-1.92 22.00,0.00"/>
    <edge id="E2RE" from="E" to="RE" priority="2" numLanes="2" speed="13.89"/>
    <edge id="RE2E" from="RE" to="E" priority="2" numLanes="2" speed="13.89"/>
    <edge id="N2RN" from="N" to="RN" priority="2" numLanes="2" speed="13.89"/>
    <edge id="RN2N" from="RN" to="N" priority="2" numLanes="2" speed="13.89"/>
    <edge id="W2RW" from="W" to="RW" priority="2" numLanes="2" speed="13.89"/>
    <edge id="RW2W" from="RW" to="W" priority="2" numLanes="2" speed="13.89"/>
    <edge id="S2RS" from="S" to="RS" priority="2" numLanes="2" speed="13.89"/>
    <edge id="RS2S" from="RS" to="S" priority="2" numLanes="2" speed="13.89"/>
    <roundabout nodes="RE RN RW RS" edges="RE2RN RN2RW RW2RS RS2RE"/>
</edges>
