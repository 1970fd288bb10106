<?xml version="1.0" encoding="UTF-8"?>

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,20000.00,0.00" origBoundary="0.00,0.00,20000.00,0.00" projParameter="!"/>

    <edge id="road" from="a" to="b" priority="-1">
        <lane id="road_0" index="0" speed="40.00" length="20000.00" shape="0.00,-1.60 20000.00,-1.60"/>
    </edge>

    <junction id="a" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-3.20"/>
    <junction id="b" type="dead_end" x="20000.00" y="0.00" incLanes="road_0" intLanes="" shape="20000.00,-3.20 20000.00,0.00"/>

</net>
