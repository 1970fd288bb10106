<?xml version="1.0" encoding="UTF-8"?>

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,5000.00,0.00" origBoundary="0.00,0.00,5000.00,0.00" projParameter="!"/>

    <edge id=":mid_0" function="internal">
        <lane id=":mid_0_0" index="0" speed="33.33" length="0.10" shape="2500.00,-8.00 2500.00,-8.00"/>
        <lane id=":mid_0_1" index="1" speed="33.33" length="0.10" shape="2500.00,-4.80 2500.00,-4.80"/>
        <lane id=":mid_0_2" index="2" speed="33.33" length="0.10" shape="2500.00,-1.60 2500.00,-1.60"/>
    </edge>

    <edge id="h0" from="start" to="mid" priority="-1">
        <lane id="h0_0" index="0" speed="33.33" length="2500.00" shape="0.00,-8.00 2500.00,-8.00"/>
        <lane id="h0_1" index="1" speed="33.33" length="2500.00" shape="0.00,-4.80 2500.00,-4.80"/>
        <lane id="h0_2" index="2" speed="33.33" length="2500.00" shape="0.00,-1.60 2500.00,-1.60"/>
    </edge>
    <edge id="h1" from="mid" to="end" priority="-1">
        <lane id="h1_0" index="0" speed="33.33" length="2500.00" shape="2500.00,-8.00 5000.00,-8.00"/>
        <lane id="h1_1" index="1" speed="33.33" length="2500.00" shape="2500.00,-4.80 5000.00,-4.80"/>
        <lane id="h1_2" index="2" speed="33.33" length="2500.00" shape="2500.00,-1.60 5000.00,-1.60"/>
    </edge>

    <junction id="end" type="dead_end" x="5000.00" y="0.00" incLanes="h1_0 h1_1 h1_2" intLanes="" shape="5000.00,-9.60 5000.00,0.00"/>
    <junction id="mid" type="priority" x="2500.00" y="0.00" incLanes="h0_0 h0_1 h0_2" intLanes=":mid_0_0 :mid_0_1 :mid_0_2" shape="2500.00,0.00 2500.00,-9.60 2500.00,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-9.60"/>

    <connection from="h0" to="h1" fromLane="0" toLane="0" via=":mid_0_0" dir="s" state="M"/>
    <connection from="h0" to="h1" fromLane="1" toLane="1" via=":mid_0_1" dir="s" state="M"/>
    <connection from="h0" to="h1" fromLane="2" toLane="2" via=":mid_0_2" dir="s" state="M"/>

    <connection from=":mid_0" to="h1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":mid_0" to="h1" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":mid_0" to="h1" fromLane="2" toLane="2" dir="s" state="M"/>

</net>
