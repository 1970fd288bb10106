<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="start" x="0" y="0" type="priority"/>
    <node id="mid" x="2500" y="0" type="priority"/>
    <node id="end" x="5000" y="0" type="priority"/>
</nodes>
