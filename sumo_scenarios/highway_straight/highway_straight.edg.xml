<?xml version="1.0" encoding="UTF-8"?>
<!-- 5 km, three lanes, 120 km/h. Split in two edges only so detectors/rerouters could be added at "mid". -->
<edges>
    <edge id="h0" from="start" to="mid" numLanes="3" speed="33.33"/>
    <edge id="h1" from="mid" to="end" numLanes="3" speed="33.33"/>
</edges>
