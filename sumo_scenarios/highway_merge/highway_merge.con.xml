<?xml version="1.0" encoding="UTF-8"?>
<!-- Explicit lane wiring so the ramp feeds only the acceleration lane and that lane ends. -->
<connections>
    <connection from="main_in" to="acc" fromLane="0" toLane="1"/>
    <connection from="main_in" to="acc" fromLane="1" toLane="2"/>
    <connection from="ramp" to="acc" fromLane="0" toLane="0"/>
    <connection from="acc" to="main_out" fromLane="1" toLane="0"/>
    <connection from="acc" to="main_out" fromLane="2" toLane="1"/>
</connections>
