<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane urban expressway (50 km/h) with an on-ramp whose acceleration lane ends after 80 m: a driver on the
     ramp must find a gap in the main line within it (the driver-style world's merge layout). -->
<nodes>
    <node id="q_in" x="0.0" y="0.0" type="priority"/>
    <node id="q_ramp" x="150.0" y="-110.0" type="priority"/>
    <node id="q_merge" x="400.0" y="0.0" type="priority"/>
    <node id="q_drop" x="480.0" y="0.0" type="priority"/>
    <node id="q_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
