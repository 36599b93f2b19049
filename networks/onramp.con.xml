<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="m1" to="m2" fromLane="0" toLane="1"/>
    <connection from="m1" to="m2" fromLane="1" toLane="2"/>
    <connection from="r1" to="m2" fromLane="0" toLane="0"/>
    <connection from="m2" to="m3" fromLane="1" toLane="0"/>
    <connection from="m2" to="m3" fromLane="2" toLane="1"/>
</connections>
