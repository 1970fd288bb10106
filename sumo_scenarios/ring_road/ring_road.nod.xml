<?xml version="1.0" encoding="UTF-8"?>
<!-- Ring of circumference ~260 m (Sugiyama et al. 2008 used 230 m with 22 cars). -->
<nodes>
    <node id="n0" x="39.780" y="0.000" type="priority"/>
    <node id="n1" x="0.000" y="39.780" type="priority"/>
    <node id="n2" x="-39.780" y="0.000" type="priority"/>
    <node id="n3" x="-0.000" y="-39.780" type="priority"/>
</nodes>
