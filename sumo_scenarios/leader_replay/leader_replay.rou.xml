<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <!-- No background traffic: only the leader (inserted by the harness, speed set every step) and the ego. -->
    <vType id="leader_type" vClass="passenger" accel="10" decel="10" emergencyDecel="10" length="4.5" minGap="0" maxSpeed="70" color="0,0,1"/>
    <vType id="ego_type" vClass="passenger" accel="3.0" decel="9.0" emergencyDecel="9.0" length="4.5" minGap="2.5" maxSpeed="70" color="1,0,0"/>
    <route id="ego_route" edges="road"/>
    <route id="leader_route" edges="road"/>
</routes>
