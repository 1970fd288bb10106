<?xml version="1.0" encoding="UTF-8"?>
<!-- East-west arterial with three signalised cross streets 250 m apart. -->
<nodes>
    <node id="W" x="0" y="0" type="priority"/>
    <node id="J1" x="250" y="0" type="traffic_light"/>
    <node id="J2" x="500" y="0" type="traffic_light"/>
    <node id="J3" x="750" y="0" type="traffic_light"/>
    <node id="E" x="1000" y="0" type="priority"/>
    <node id="N1" x="250" y="150" type="priority"/>
    <node id="S1" x="250" y="-150" type="priority"/>
    <node id="N2" x="500" y="150" type="priority"/>
    <node id="S2" x="500" y="-150" type="priority"/>
    <node id="N3" x="750" y="150" type="priority"/>
    <node id="S3" x="750" y="-150" type="priority"/>
</nodes>
