<?xml version="1.0" encoding="UTF-8"?>
<!-- Lane 0 (right) turns right or goes straight, lane 1 (left) goes straight or turns left. -->
<connections>
    <connection from="w_in" to="s_out" fromLane="0" toLane="0"/>
    <connection from="w_in" to="e_out" fromLane="0" toLane="0"/>
    <connection from="w_in" to="e_out" fromLane="1" toLane="1"/>
    <connection from="w_in" to="n_out" fromLane="1" toLane="1"/>
    <connection from="e_in" to="n_out" fromLane="0" toLane="0"/>
    <connection from="e_in" to="w_out" fromLane="0" toLane="0"/>
    <connection from="e_in" to="w_out" fromLane="1" toLane="1"/>
    <connection from="e_in" to="s_out" fromLane="1" toLane="1"/>
    <connection from="s_in" to="e_out" fromLane="0" toLane="0"/>
    <connection from="s_in" to="n_out" fromLane="0" toLane="0"/>
    <connection from="s_in" to="n_out" fromLane="1" toLane="1"/>
    <connection from="s_in" to="w_out" fromLane="1" toLane="1"/>
    <connection from="n_in" to="w_out" fromLane="0" toLane="0"/>
    <connection from="n_in" to="s_out" fromLane="0" toLane="0"/>
    <connection from="n_in" to="s_out" fromLane="1" toLane="1"/>
    <connection from="n_in" to="e_out" fromLane="1" toLane="1"/>
</connections>
