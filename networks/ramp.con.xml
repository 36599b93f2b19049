<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="q1" to="q2" fromLane="0" toLane="1"/>
    <connection from="q1" to="q2" fromLane="1" toLane="2"/>
    <connection from="qr" to="q2" fromLane="0" toLane="0"/>
    <connection from="q2" to="q3" fromLane="1" toLane="0"/>
    <connection from="q2" to="q3" fromLane="2" toLane="1"/>
</connections>
