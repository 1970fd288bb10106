<?xml version="1.0" encoding="UTF-8"?>
<!-- One straight 20 km lane: long enough for ~30 min of following at 11 m/s, no junctions to disturb the pair. -->
<edges>
    <edge id="road" from="a" to="b" numLanes="1" speed="40.0"/>
</edges>
