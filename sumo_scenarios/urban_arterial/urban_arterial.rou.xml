<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <vType id="car" vClass="passenger" carFollowModel="Krauss" accel="2.6" decel="4.5" sigma="0.5" tau="1.0" length="4.5" minGap="2.5" maxSpeed="20"/>
    <vType id="ego_type" vClass="passenger" accel="3.0" decel="9.0" emergencyDecel="9.0" length="4.5" minGap="2.5" maxSpeed="70" color="1,0,0"/>
    <route id="ego_route" edges="W_J1 J1_J2 J2_J3 J3_E"/>
    <flow id="eb" type="car" begin="0" end="86400" vehsPerHour="600" from="W_J1" to="J3_E" departLane="best" departSpeed="max"/>
    <flow id="wb" type="car" begin="0" end="86400" vehsPerHour="600" from="E_J3" to="J1_W" departLane="best" departSpeed="max"/>
    <flow id="nb1" type="car" begin="0" end="86400" vehsPerHour="150" from="S1_J1" to="J1_N1" departSpeed="max"/>
    <flow id="sb1" type="car" begin="0" end="86400" vehsPerHour="150" from="N1_J1" to="J1_S1" departSpeed="max"/>
    <flow id="nb2" type="car" begin="0" end="86400" vehsPerHour="150" from="S2_J2" to="J2_N2" departSpeed="max"/>
    <flow id="sb2" type="car" begin="0" end="86400" vehsPerHour="150" from="N2_J2" to="J2_S2" departSpeed="max"/>
    <flow id="nb3" type="car" begin="0" end="86400" vehsPerHour="150" from="S3_J3" to="J3_N3" departSpeed="max"/>
    <flow id="sb3" type="car" begin="0" end="86400" vehsPerHour="150" from="N3_J3" to="J3_S3" departSpeed="max"/>
</routes>
