<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="d1" to="d2" fromLane="0" toLane="0"/>
</connections>
