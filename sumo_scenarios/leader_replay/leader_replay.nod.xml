<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="a" x="0" y="0" type="priority"/>
    <node id="b" x="20000" y="0" type="priority"/>
</nodes>
