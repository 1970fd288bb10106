<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <vType id="car" vClass="passenger" carFollowModel="Krauss" accel="2.6" decel="4.5" sigma="0.5" tau="1.0" length="4.5" minGap="2.5" maxSpeed="40" speedFactor="normc(1.0,0.1,0.8,1.2)"/>
    <vType id="ego_type" vClass="passenger" accel="3.0" decel="9.0" emergencyDecel="9.0" length="4.5" minGap="2.5" maxSpeed="70" color="1,0,0"/>
    <route id="mainline" edges="main_in acc main_out"/>
    <route id="onramp" edges="ramp acc main_out"/>
    <route id="ego_route" edges="ramp acc main_out"/>
    <flow id="main" type="car" route="mainline" begin="0" end="86400" vehsPerHour="2400" departLane="random" departSpeed="desired"/>
    <flow id="ramp" type="car" route="onramp" begin="0" end="86400" vehsPerHour="300" departLane="0" departSpeed="desired"/>
</routes>
