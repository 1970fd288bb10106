<?xml version="1.0" encoding="UTF-8"?>

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="-39.78,-39.78,39.78,39.78" origBoundary="-39.78,-39.78,39.78,39.78" projParameter="!"/>

    <edge id=":n0_0" function="internal">
        <lane id=":n0_0_0" index="0" speed="15.00" length="0.21" shape="41.38,-0.10 41.38,-0.04 41.38,0.00 41.38,0.04 41.38,0.10"/>
    </edge>
    <edge id=":n1_0" function="internal">
        <lane id=":n1_0_0" index="0" speed="15.00" length="0.21" shape="0.10,41.38 0.04,41.38 -0.00,41.38 -0.04,41.38 -0.10,41.38"/>
    </edge>
    <edge id=":n2_0" function="internal">
        <lane id=":n2_0_0" index="0" speed="15.00" length="0.21" shape="-41.38,0.10 -41.38,0.04 -41.38,-0.00 -41.38,-0.04 -41.38,-0.10"/>
    </edge>
    <edge id=":n3_0" function="internal">
        <lane id=":n3_0_0" index="0" speed="15.00" length="0.21" shape="-0.10,-41.38 -0.04,-41.38 0.00,-41.38 0.04,-41.38 0.10,-41.38"/>
    </edge>

    <edge id="e0" from="n0" to="n1" priority="-1" shape="39.78,0.00 39.44,5.19 38.42,10.30 36.75,15.22 34.45,19.89 31.56,24.22 28.13,28.13 24.22,31.56 19.89,34.45 15.22,36.75 10.30,38.42 5.19,39.44 0.00,39.78">
        <lane id="e0_0" index="0" speed="15.00" length="64.75" shape="41.38,0.10 41.03,5.40 39.97,10.72 38.23,15.83 35.84,20.69 32.83,25.20 29.26,29.26 25.20,32.83 20.69,35.84 15.83,38.23 10.72,39.97 5.40,41.03 0.10,41.38"/>
    </edge>
    <edge id="e1" from="n1" to="n2" priority="-1" shape="0.00,39.78 -5.19,39.44 -10.30,38.42 -15.22,36.75 -19.89,34.45 -24.22,31.56 -28.13,28.13 -31.56,24.22 -34.45,19.89 -36.75,15.22 -38.42,10.30 -39.44,5.19 -39.78,0.00">
        <lane id="e1_0" index="0" speed="15.00" length="64.75" shape="-0.10,41.38 -5.40,41.03 -10.72,39.97 -15.83,38.23 -20.69,35.84 -25.20,32.83 -29.26,29.26 -32.83,25.20 -35.84,20.69 -38.23,15.83 -39.97,10.72 -41.03,5.40 -41.38,0.10"/>
    </edge>
    <edge id="e2" from="n2" to="n3" priority="-1" shape="-39.78,0.00 -39.44,-5.19 -38.42,-10.30 -36.75,-15.22 -34.45,-19.89 -31.56,-24.22 -28.13,-28.13 -24.22,-31.56 -19.89,-34.45 -15.22,-36.75 -10.30,-38.42 -5.19,-39.44 0.00,-39.78">
        <lane id="e2_0" index="0" speed="15.00" length="64.75" shape="-41.38,-0.10 -41.03,-5.40 -39.97,-10.72 -38.23,-15.83 -35.84,-20.69 -32.83,-25.20 -29.26,-29.26 -25.20,-32.83 -20.69,-35.84 -15.83,-38.23 -10.72,-39.97 -5.40,-41.03 -0.10,-41.38"/>
    </edge>
    <edge id="e3" from="n3" to="n0" priority="-1" shape="0.00,-39.78 5.19,-39.44 10.30,-38.42 15.22,-36.75 19.89,-34.45 24.22,-31.56 28.13,-28.13 31.56,-24.22 34.45,-19.89 36.75,-15.22 38.42,-10.30 39.44,-5.19 39.78,0.00">
        <lane id="e3_0" index="0" speed="15.00" length="64.75" shape="0.10,-41.38 5.40,-41.03 10.72,-39.97 15.83,-38.23 20.69,-35.84 25.20,-32.83 29.26,-29.26 32.83,-25.20 35.84,-20.69 38.23,-15.83 39.97,-10.72 41.03,-5.40 41.38,-0.10"/>
    </edge>

    <junction id="n0" type="priority" x="39.78" y="0.00" incLanes="e3_0" intLanes=":n0_0_0" shape="42.97,-0.21 39.78,0.00 42.97,0.21 42.98,0.05 42.98,-0.00 42.98,-0.12">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="n1" type="priority" x="0.00" y="39.78" incLanes="e0_0" intLanes=":n1_0_0" shape="0.21,42.97 -0.00,39.78 -0.21,42.97 -0.05,42.98 0.00,42.98 0.12,42.98">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="n2" type="priority" x="-39.78" y="0.00" incLanes="e1_0" intLanes=":n2_0_0" shape="-42.97,0.21 -39.78,-0.00 -42.97,-0.21 -42.98,-0.05 -42.98,0.00 -42.98,0.12">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="n3" type="priority" x="0.00" y="-39.78" incLanes="e2_0" intLanes=":n3_0_0" shape="-0.00,-39.78 0.21,-42.97 0.05,-42.98 -0.00,-42.98 -0.12,-42.98">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>

    <connection from="e0" to="e1" fromLane="0" toLane="0" via=":n1_0_0" dir="s" state="M"/>
    <connection from="e1" to="e2" fromLane="0" toLane="0" via=":n2_0_0" dir="s" state="M"/>
    <connection from="e2" to="e3" fromLane="0" toLane="0" via=":n3_0_0" dir="s" state="M"/>
    <connection from="e3" to="e0" fromLane="0" toLane="0" via=":n0_0_0" dir="s" state="M"/>

    <connection from=":n0_0" to="e0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":n1_0" to="e1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":n2_0" to="e2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":n3_0" to="e3" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
