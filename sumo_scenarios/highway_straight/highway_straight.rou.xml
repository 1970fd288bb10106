<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <!-- Background: a car/truck mix, ~3000 veh/h over three lanes (moderate, not congested). -->
    <vType id="car" vClass="passenger" carFollowModel="Krauss" accel="2.6" decel="4.5" sigma="0.5" tau="1.0" length="4.5" minGap="2.5" maxSpeed="40" speedFactor="normc(1.0,0.1,0.8,1.2)"/>
    <vType id="truck" vClass="truck" carFollowModel="Krauss" accel="1.0" decel="3.5" sigma="0.3" tau="1.5" length="12.0" minGap="3.0" maxSpeed="25"/>
    <!-- The ego type; its car-following model only matters when SUMO drives the ego (autopilot). -->
    <vType id="ego_type" vClass="passenger" accel="3.0" decel="9.0" emergencyDecel="9.0" length="4.5" minGap="2.5" maxSpeed="70" color="1,0,0"/>
    <route id="main" edges="h0 h1"/>
    <route id="ego_route" edges="h0 h1"/>
    <flow id="cars" type="car" route="main" begin="0" end="86400" vehsPerHour="2600" departLane="random" departSpeed="desired" departPos="base"/>
    <flow id="trucks" type="truck" route="main" begin="0" end="86400" vehsPerHour="400" departLane="0" departSpeed="desired" departPos="base"/>
</routes>
