<?xml version="1.0" encoding="UTF-8"?>

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,-120.00,2500.00,0.00" origBoundary="0.00,-120.00,2500.00,0.00" projParameter="!"/>

    <edge id=":acc_end_0" function="internal">
        <lane id=":acc_end_0_0" index="0" speed="33.33" length="8.00" shape="1246.00,-4.80 1254.00,-4.80"/>
        <lane id=":acc_end_0_1" index="1" speed="33.33" length="8.00" shape="1246.00,-1.60 1254.00,-1.60"/>
    </edge>
    <edge id=":merge_0" function="internal">
        <lane id=":merge_0_0" index="0" speed="25.40" length="3.46" shape="977.24,-8.50 978.22,-8.21 978.91,-8.06 979.61,-8.01 980.64,-8.00"/>
    </edge>
    <edge id=":merge_1" function="internal">
        <lane id=":merge_1_0" index="0" speed="33.33" length="3.47" shape="977.17,-4.80 980.64,-4.80"/>
        <lane id=":merge_1_1" index="1" speed="33.33" length="3.47" shape="977.17,-1.60 980.64,-1.60"/>
    </edge>

    <edge id="acc" from="merge" to="acc_end" priority="-1">
        <lane id="acc_0" index="0" speed="33.33" length="265.36" acceleration="1" shape="980.64,-8.00 1246.00,-8.00"/>
        <lane id="acc_1" index="1" speed="33.33" length="265.36" shape="980.64,-4.80 1246.00,-4.80"/>
        <lane id="acc_2" index="2" speed="33.33" length="265.36" shape="980.64,-1.60 1246.00,-1.60"/>
    </edge>
    <edge id="main_in" from="start" to="merge" priority="-1">
        <lane id="main_in_0" index="0" speed="33.33" length="977.17" shape="0.00,-4.80 977.17,-4.80"/>
        <lane id="main_in_1" index="1" speed="33.33" length="977.17" shape="0.00,-1.60 977.17,-1.60"/>
    </edge>
    <edge id="main_out" from="acc_end" to="end" priority="-1">
        <lane id="main_out_0" index="0" speed="33.33" length="1246.00" shape="1254.00,-4.80 2500.00,-4.80"/>
        <lane id="main_out_1" index="1" speed="33.33" length="1246.00" shape="1254.00,-1.60 2500.00,-1.60"/>
    </edge>
    <edge id="ramp" from="ramp_start" to="merge" priority="-1">
        <lane id="ramp_0" index="0" speed="22.22" length="393.37" shape="600.46,-121.53 977.24,-8.50"/>
    </edge>

    <junction id="acc_end" type="priority" x="1250.00" y="0.00" incLanes="acc_0 acc_1 acc_2" intLanes=":acc_end_0_0 :acc_end_0_1" shape="1254.00,0.00 1254.00,-6.40 1250.97,-7.23 1249.03,-8.77 1247.79,-9.36 1246.00,-9.60 1246.00,0.00">
        <request index="0" response="00" foes="00" cont="0"/>
        <request index="1" response="00" foes="00" cont="0"/>
    </junction>
    <junction id="end" type="dead_end" x="2500.00" y="0.00" incLanes="main_out_0 main_out_1" intLanes="" shape="2500.00,-6.40 2500.00,0.00"/>
    <junction id="merge" type="priority" x="1000.00" y="0.00" incLanes="ramp_0 main_in_0 main_in_1" intLanes=":merge_0_0 :merge_1_0 :merge_1_1" shape="980.64,0.00 980.64,-9.60 979.53,-9.62 979.14,-9.66 978.76,-9.73 978.31,-9.85 977.70,-10.03 976.78,-6.97 977.17,-6.40 977.17,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="ramp_start" type="dead_end" x="600.00" y="-120.00" incLanes="" intLanes="" shape="600.00,-120.00 600.92,-123.07"/>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-6.40"/>

    <connection from="acc" to="main_out" fromLane="1" toLane="0" via=":acc_end_0_0" dir="s" state="M"/>
    <connection from="acc" to="main_out" fromLane="2" toLane="1" via=":acc_end_0_1" dir="s" state="M"/>
    <connection from="main_in" to="acc" fromLane="0" toLane="1" via=":merge_1_0" dir="s" state="M"/>
    <connection from="main_in" to="acc" fromLane="1" toLane="2" via=":merge_1_1" dir="s" state="M"/>
    <connection from="ramp" to="acc" fromLane="0" toLane="0" via=":merge_0_0" dir="s" state="M"/>

    <connection from=":acc_end_0" to="main_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":acc_end_0" to="main_out" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":merge_0" to="acc" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":merge_1" to="acc" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":merge_1" to="acc" fromLane="1" toLane="2" dir="s" state="M"/>

</net>
