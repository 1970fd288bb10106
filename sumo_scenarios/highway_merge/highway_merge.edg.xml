<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="main_in" from="start" to="merge" numLanes="2" speed="33.33"/>
    <!-- lane 0 of "acc" is the acceleration lane fed by the ramp; it has no successor, so ramp traffic must change left. -->
    <edge id="acc" from="merge" to="acc_end" numLanes="3" speed="33.33"/>
    <edge id="main_out" from="acc_end" to="end" numLanes="2" speed="33.33"/>
    <edge id="ramp" from="ramp_start" to="merge" numLanes="1" speed="22.22"/>
</edges>
