<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="x1" to="x2" fromLane="0" toLane="0"/>
    <connection from="x1" to="x2" fromLane="1" toLane="1"/>
    <connection from="x1" to="x2" fromLane="2" toLane="2"/>
    <connection from="x1" to="xoff" fromLane="0" toLane="0"/>
</connections>
