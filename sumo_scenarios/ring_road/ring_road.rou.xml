<?xml version="1.0" encoding="UTF-8"?>
<!-- 21 ring vehicles + the ego (inserted by the harness at e0 pos 10) = 22 cars on ~260 m, evenly
     spaced at rest, as in Sugiyama et al. (2008). Routes start on each of the four edges and repeat
     2000 laps (~520 km) so every car keeps circling for any realistic session. Regenerate the
     positions with the snippet in README.md if the ring geometry changes. -->
<routes>
    <!-- IDM with a soft accel (0.8 m/s2), T = 1.2 s and a 0.5 s action step (a human-like reaction
         delay): at this density the platoon is string-unstable, so small perturbations (speedFactor
         spread, the ego) grow into stop-and-go waves within ~2 min. Krauss dawdling at dt = 0.1 s
         averages out and stays uniform, which is why it is not used here. -->
    <vType id="ring_car" vClass="passenger" carFollowModel="IDM" accel="0.8" decel="1.5" tau="1.2" actionStepLength="0.5" length="4.5" minGap="2.0" maxSpeed="15"/>
    <vType id="ego_type" vClass="passenger" accel="3.0" decel="9.0" emergencyDecel="9.0" length="4.5" minGap="2.0" maxSpeed="70" color="1,0,0"/>
    <route id="r0" edges="e0 e1 e2 e3" repeat="2000"/>
    <route id="r1" edges="e1 e2 e3 e0" repeat="2000"/>
    <route id="r2" edges="e2 e3 e0 e1" repeat="2000"/>
    <route id="r3" edges="e3 e0 e1 e2" repeat="2000"/>
    <route id="ego_route" edges="e0 e1 e2 e3" repeat="2000"/>
    <vehicle id="ring01" type="ring_car" route="r0" depart="0" departPos="21.81" departSpeed="0"/>
    <vehicle id="ring02" type="ring_car" route="r0" depart="0" departPos="33.62" departSpeed="0"/>
    <vehicle id="ring03" type="ring_car" route="r0" depart="0" departPos="45.43" departSpeed="0"/>
    <vehicle id="ring04" type="ring_car" route="r0" depart="0" departPos="57.24" departSpeed="0"/>
    <vehicle id="ring05" type="ring_car" route="r1" depart="0" departPos="4.09" departSpeed="0"/>
    <vehicle id="ring06" type="ring_car" route="r1" depart="0" departPos="15.91" departSpeed="0"/>
    <vehicle id="ring07" type="ring_car" route="r1" depart="0" departPos="27.72" departSpeed="0"/>
    <vehicle id="ring08" type="ring_car" route="r1" depart="0" departPos="39.53" departSpeed="0"/>
    <vehicle id="ring09" type="ring_car" route="r1" depart="0" departPos="51.34" departSpeed="0"/>
    <vehicle id="ring10" type="ring_car" route="r1" depart="0" departPos="63.15" departSpeed="0"/>
    <vehicle id="ring11" type="ring_car" route="r2" depart="0" departPos="10.00" departSpeed="0"/>
    <vehicle id="ring12" type="ring_car" route="r2" depart="0" departPos="21.81" departSpeed="0"/>
    <vehicle id="ring13" type="ring_car" route="r2" depart="0" departPos="33.62" departSpeed="0"/>
    <vehicle id="ring14" type="ring_car" route="r2" depart="0" departPos="45.43" departSpeed="0"/>
    <vehicle id="ring15" type="ring_car" route="r2" depart="0" departPos="57.24" departSpeed="0"/>
    <vehicle id="ring16" type="ring_car" route="r3" depart="0" departPos="4.09" departSpeed="0"/>
    <vehicle id="ring17" type="ring_car" route="r3" depart="0" departPos="15.91" departSpeed="0"/>
    <vehicle id="ring18" type="ring_car" route="r3" depart="0" departPos="27.72" departSpeed="0"/>
    <vehicle id="ring19" type="ring_car" route="r3" depart="0" departPos="39.53" departSpeed="0"/>
    <vehicle id="ring20" type="ring_car" route="r3" depart="0" departPos="51.34" departSpeed="0"/>
    <vehicle id="ring21" type="ring_car" route="r3" depart="0" departPos="63.15" departSpeed="0"/>
</routes>
