<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="b1" to="b2" fromLane="0" toLane="0"/>
</connections>
