<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane highway; an on-ramp joins at "merge" and an acceleration lane ends at "acc_end". -->
<nodes>
    <node id="start" x="0" y="0" type="priority"/>
    <node id="merge" x="1000" y="0" type="priority"/>
    <node id="acc_end" x="1250" y="0" type="priority"/>
    <node id="end" x="2500" y="0" type="priority"/>
    <node id="ramp_start" x="600" y="-120" type="priority"/>
</nodes>
