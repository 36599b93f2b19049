<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="q1" from="q_in" to="q_merge" numLanes="2" speed="13.89"/>
    <edge id="qr" from="q_ramp" to="q_merge" numLanes="1" speed="13.89" shape="150.0,-110.0 300.0,-30.0 400.0,-8.0"/>
    <edge id="q2" from="q_merge" to="q_drop" numLanes="3" speed="13.89"/>
    <edge id="q3" from="q_drop" to="q_out" numLanes="2" speed="13.89"/>
</edges>
