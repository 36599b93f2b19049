<?xml version="1.0" encoding="UTF-8"?>
<!-- Curved two-lane arterial: a left arc and a right arc of radius 150 m between straight sections. -->
<nodes>
    <node id="a_in" x="0.000" y="0.000" type="priority"/>
    <node id="a_1" x="298.153" y="126.535" type="priority"/>
    <node id="a_2" x="446.307" y="253.070" type="priority"/>
    <node id="a_out" x="596.307" y="253.070" type="priority"/>
</nodes>
